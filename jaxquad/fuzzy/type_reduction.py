"""Center-of-sets type reduction of an interval type-2 rule base (Eqs. 3-4).

For consequents ``theta_l, theta_r`` (M,) and firing intervals ``[w_lower, w_upper]`` (M,)::

    y_l = min_{w in [w_lower, w_upper]} sum(theta_l w) / sum(w) = theta_l . xi_l
    y_r = max_{w in [w_lower, w_upper]} sum(theta_r w) / sum(w) = theta_r . xi_r

Methods (a static ``method`` argument, like MATLAB's ``TypeReductionMethod``):

``"exact"`` (default)
    Karnik-Mendel's fixed point without iteration or sorting. The optimum of ``y_l`` gives the
    upper weight to every rule whose consequent is ``<= y_l`` and the lower weight to the rest,
    so it is one of M+1 threshold candidates: "upper where ``theta_i <= theta_j``" for each j,
    plus "all lower"; the smallest ratio wins (largest for ``y_r``, first one on ties). The
    rule axis is unrolled (M is static: 3 or 9 in the controllers): every candidate is a few
    elementwise selects and sums over the *other* axes, which stay whole arrays. So the
    work is O(M^2) elementwise operations on arrays of the batch shape, no ``argsort``, no
    gather: with a trailing batch (lane) axis XLA:CPU vectorises all of it
    (:func:`jaxquad.sim.rollout` on lanes, ``benchmarks.bench_fuzzy``). Each candidate's score
    is a single division and the shared scales end in one too: XLA:CPU copies cheap
    elementwise producers into every consuming fusion but never a division, so these are
    the points where intermediates are computed once (written naively, the M outputs each
    re-derived every candidate: 3.5x the arithmetic of the whole closed-loop step).
``"exact_onehot"``
    The same candidates as one (M+1, M) comparison mask per rule base, the winner picked by a
    one-hot matmul (the previous default, kept as a cross-check).
``"exact_sort"``
    The same fixed point from ``argsort`` over the M+1 switch points.
``"nie_tan"``
    Nie-Tan closed form: ``xi_l = xi_r = (w_lower + w_upper) / sum(w_lower + w_upper)``.
``"km"``
    Iterative Karnik-Mendel (reference implementation for tests; slow, not for rollouts).

Conventions: ties need no care (a rule whose consequent equals ``y_l`` may take any weight);
zero lower strengths are fine; if every *upper* strength is zero the rule base does not fire
and the result is ``y_l = y_r = 0`` with ``xi_l = xi_r = 0`` and zero gradients.
XLA:CPU flushes subnormals to zero, so strengths below the smallest normal number (about
1e-38 in float32) count as zero. Before the candidates are compared the strengths are scaled by
a power of two close to the inverse geometric mean of their largest and smallest positive value
(exact, a ``stop_gradient`` constant; the result is scale invariant), so tiny but normal
strengths do not underflow in ``theta * w`` (which would mis-rank candidates that only tiny
strengths carry).
The exact methods are differentiable almost everywhere: ``d y_l / d theta_l = xi_l`` and the
weights' gradients flow through the selected candidate (``d y_l / d w_i = (theta_l_i - y_l) /
sum(w)`` for the bound in use); the final ``w / sum(w)`` is differentiated at a sum of ~1 so
that these stay accurate for very small or large strengths.

The rule axis is ``axis`` (default the last one); all other axes broadcast.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax import Array

from jaxquad.fuzzy import cross_check
from jaxquad.fuzzy.scaling import power_of_two_scale as _scale
from jaxquad.numerics.fusion import materialize
from jaxquad.numerics.unrolled import unroll

__all__ = ["type_reduce", "type_reduce_basis", "weighted_average_basis", "METHODS"]

METHODS = ("exact", "exact_onehot", "exact_sort", "nie_tan", "km")


def _total(xs: list[Array]) -> Array:
    return functools.reduce(jnp.add, xs)


def _divide_rules(w: list[Array]) -> list[Array]:
    """:func:`_divide` on a list of rule strengths (``w / sum(w)``, 0 if nothing fires)."""
    den = _total(w)
    c = jax.lax.stop_gradient(1.0 / jnp.where(den > 0, den, 1.0))
    v = [wi * c for wi in w]
    s = _total(v)
    ok = s > 0
    inv = jnp.where(ok, 1.0 / jnp.where(ok, s, 1.0), 0.0)  # one division, shared by all
    return [vi * inv for vi in v]


def _score(num: Array, den: Array, maximize: bool) -> Array:
    """Candidate score ``num / den`` (negated to maximise), ``+inf`` where ``den = 0``.

    One division yields the score itself (``1 / 0 = inf`` marks the invalid candidates):
    XLA keeps divisions in their own fusion, so the candidate sums are computed once and
    not again inside every consumer of the score.
    """
    ok = den > 0
    score = jnp.where(ok, -num if maximize else num, 1.0) / jnp.where(ok, den, 0.0)
    return jax.lax.stop_gradient(score)  # only compared: the gradient flows through W


def _exact_rules(theta: list[Array], w_a: list[Array], w_b: list[Array], maximize: bool):
    """Threshold candidates with the rule axis unrolled; each list entry is one rule.

    Candidate 0 is all ``w_b``; candidate j + 1 gives ``w_a`` to the rules with
    ``theta_i <= theta_j``. Only the winning threshold is carried through the scan over the
    candidates; its weights are rebuilt once at the end (the gradient flows through them).
    """
    m = len(theta)
    best = thr = None
    for j in range(-1, m):
        if j < 0:
            W, cut = w_b, jnp.full_like(theta[0], -jnp.inf)
        else:
            W, cut = [jnp.where(theta[i] <= theta[j], w_a[i], w_b[i]) for i in range(m)], theta[j]
        score = _score(_total([w * t for w, t in zip(W, theta, strict=True)]), _total(W), maximize)
        if best is None:
            best, thr = score, cut
        else:
            take = score < best
            best, thr = jnp.where(take, score, best), jnp.where(take, cut, thr)
    thr = materialize(thr)  # the selection chain once, not once per rule that reads it
    return _divide_rules([jnp.where(theta[i] <= thr, w_a[i], w_b[i]) for i in range(m)])


def _normalise_rules(lo: list[Array], up: list[Array]) -> tuple[list[Array], list[Array]]:
    """:func:`~jaxquad.fuzzy.scaling.normalise` on lists of rule strengths."""
    big = functools.reduce(jnp.maximum, (*lo, *up))
    small = big
    for a in (*lo, *up):
        small = jnp.minimum(small, jnp.where(a > 0, a, big))
    c = _scale(big, small)
    return [a * c for a in lo], [b * c for b in up]


def _basis_rules(theta_l, theta_r, w_lower, w_upper, method: str, axis: int):
    """``(xi_l, xi_r)`` with the rule axis ``axis`` unrolled ("exact", "nie_tan")."""
    arrays = jnp.broadcast_arrays(theta_l, theta_r, w_lower, w_upper)
    axis = axis % arrays[0].ndim
    tl, tr, lo, up = (unroll(a, axis) for a in arrays)
    lo, up = _normalise_rules(lo, up)
    if method == "nie_tan":
        xi_l = xi_r = _divide_rules([a + b for a, b in zip(lo, up, strict=True)])
    else:
        xi_l = _exact_rules(tl, up, lo, False)
        xi_r = _exact_rules(tr, lo, up, True)
    return jnp.stack(xi_l, axis), jnp.stack(xi_r, axis)


def type_reduce_basis(
    theta_l: Array,
    theta_r: Array,
    w_lower: Array,
    w_upper: Array,
    method: str = "exact",
    axis: int = -1,
) -> tuple[Array, Array]:
    """Fuzzy basis vectors ``(xi_l, xi_r)`` of Eq. 4 (and Eq. 11): ``y_l = theta_l . xi_l``.

    Args: consequents and firing intervals, broadcastable, with the M rules on ``axis``
    (static, like ``method``); every other axis is a batch axis.
    Returns: ``xi_l, xi_r`` of the broadcast shape; each sums to 1 over ``axis`` (or is 0
    if nothing fires).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if method in ("exact", "nie_tan"):
        return _basis_rules(theta_l, theta_r, w_lower, w_upper, method, axis)
    args = (jnp.moveaxis(a, axis, -1) for a in (theta_l, theta_r, w_lower, w_upper))
    xi_l, xi_r = cross_check.basis(*args, method)
    return jnp.moveaxis(xi_l, -1, axis), jnp.moveaxis(xi_r, -1, axis)


def type_reduce(
    theta_l: Array,
    theta_r: Array,
    w_lower: Array,
    w_upper: Array,
    method: str = "exact",
    axis: int = -1,
) -> tuple[Array, Array]:
    """Eqs. 3-4: the interval ``(y_l, y_r)`` of the type-reduced set; crisp ``y = (y_l+y_r)/2``.

    Shapes (..., M) -> (...,), (...,) for the default ``axis=-1``. See the module docstring
    for methods and conventions.
    """
    xi_l, xi_r = type_reduce_basis(theta_l, theta_r, w_lower, w_upper, method, axis)
    return jnp.sum(theta_l * xi_l, axis), jnp.sum(theta_r * xi_r, axis)


def weighted_average_basis(w: Array, axis: int = -1) -> Array:
    """Type-1 fuzzy basis ``w / sum(w)`` (0 if nothing fires); the zero-FOU limit of Eq. 4.

    Each rule base (the rules on ``axis``) is normalised on its own.
    """
    axis = axis % w.ndim
    return jnp.stack(_divide_rules(unroll(w, axis)), axis)
