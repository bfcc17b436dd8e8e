"""Center-of-sets type reduction of an interval type-2 rule base (Eqs. 3-4).

For consequents ``theta_l, theta_r`` (M,) and firing intervals ``[w_lower, w_upper]`` (M,)::

    y_l = min_{w in [w_lower, w_upper]} sum(theta_l w) / sum(w) = theta_l . xi_l
    y_r = max_{w in [w_lower, w_upper]} sum(theta_r w) / sum(w) = theta_r . xi_r

Methods (a static ``method`` argument, like MATLAB's ``TypeReductionMethod``):

``"exact"`` (default)
    Karnik-Mendel's fixed point without iteration, sorting or division. The optimum of
    ``y_l`` gives the upper weight to every rule whose consequent is below ``y_l`` and the
    lower weight to the rest (``y_r``: the upper weight at or above ``y_r``), so the switch is
    at one of the M consequents. Candidate j switches at ``theta_j``, and the threshold is
    the smallest ``theta_j`` whose candidate passes the fixed-point test
    ``sum_i W_i (theta_i - theta_j) <= 0`` (its ratio is not above ``theta_j``;
    :func:`_exact_rules`). The test forms differences of consequents, not ratios: it finds
    the optimal vertex even where the consequents differ by less than the rounding of a
    ratio (a float32 g1_hat rule base near 1/m, where comparing the candidates' ratios picks
    a wrong vertex; tested). The rule axis is unrolled (M is static: 3 or 9 in the
    controllers): every candidate is a few elementwise selects, multiply-adds and a compare
    over the *other* axes, which stay whole arrays. So the work is O(M^2) elementwise
    operations on arrays of the batch shape, no ``argsort``, no gather: with a trailing
    batch (lane) axis XLA:CPU vectorises all of it (:func:`jaxquad.sim.rollout` on lanes,
    ``benchmarks.bench_fuzzy``). The threshold is stored once and the weights rebuilt from
    it; the shared scales end in one division: XLA:CPU copies cheap elementwise producers
    into every consuming fusion but never a division, so these are the points where
    intermediates are computed once.
``"exact_onehot"``
    The M + 1 threshold candidates (all lower strengths, then one per consequent) as one
    (M+1, M) comparison mask per rule base; the smallest candidate ratio wins, picked by a
    one-hot matmul (an earlier default, kept as a cross-check: comparing ratios, it can
    miss the optimal vertex where the consequents differ by less than their rounding).
``"exact_sort"``
    The same fixed point from ``argsort`` over the M+1 switch points.
``"nie_tan"``
    Nie-Tan closed form: ``xi_l = xi_r = (w_lower + w_upper) / sum(w_lower + w_upper)``.
``"km"``
    Iterative Karnik-Mendel (reference implementation for tests; slow, not for rollouts).

Conventions: a rule whose consequent equals ``y_l`` may take either weight without changing
``y_l``; "exact" gives it the lower one, and a rule at ``y_r`` the upper one (so equal
consequents give ``xi_l``, ``xi_r`` the normalised lower and upper strengths); zero lower
strengths are fine; if every *upper* strength is zero the rule base does not fire
and the result is ``y_l = y_r = 0`` with ``xi_l = xi_r = 0`` and zero gradients.
XLA:CPU flushes subnormals to zero, so strengths below the smallest normal number (about
1e-38 in float32) count as zero. Before the candidates are compared the strengths are scaled by
a power of two close to the inverse geometric mean of their largest and smallest positive value
(exact, a ``stop_gradient`` constant; the result is scale invariant), so tiny but normal
strengths do not underflow in the products of strengths and consequents (which would
mis-rank candidates that only tiny strengths carry).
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
from jaxquad.numerics.unrolled import broadcast_unrolled, unroll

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


def _exact_rules(theta: list[Array], lo: list[Array], up: list[Array], maximize: bool):
    """The basis of ``y_l`` (or ``y_r``, ``maximize``) of Eq. 3 by the fixed-point test, the
    rule axis unrolled; each list entry is one rule.

    The optimum of ``y_l`` gives the upper strength to the rules below it and the lower one
    to the rest; that of ``y_r`` the upper strength to the rules at or above it. Candidate j
    splits the same way at ``theta_j`` (``W^j``), and the threshold is the smallest
    ``theta_j`` with ``g_j = sum_i W^j_i (theta_i - theta_j) <= 0``, i.e. whose candidate
    ratio is ``<= theta_j``: ``g`` at ``y = theta_j`` is ``sum_i min_w w_i (theta_i - y)``
    for ``y_l`` (``max_w`` for ``y_r``), which decreases in ``y`` and vanishes at the
    bound. For ``y_l`` a candidate must also fire (``sum(W^j) > 0``): the split at a bound
    that only rules with a zero lower strength attain passes the test vacuously (``g = 0``).
    For ``y_r`` the smallest passing split always fires when the rule base does. If no
    ``y_l`` split passes, every rule takes its upper strength. The weights of the winning
    threshold are rebuilt once at the end (the gradient flows through them; a rule base
    that does not fire gets ``W = 0`` and the result 0).

    Ties: a rule whose consequent equals ``y_l`` takes its lower strength, one that equals
    ``y_r`` its upper strength; so when all consequents are equal (the adaptive systems'
    initial state) ``xi_l`` and ``xi_r`` are the lower and the upper strengths normalised.
    """
    m = len(theta)
    inside = jnp.greater_equal if maximize else jnp.less  # the rules given the upper strength
    thr = jnp.full_like(theta[0], jnp.inf)
    for j in range(m):
        W = [jnp.where(inside(theta[i], theta[j]), up[i], lo[i]) for i in range(m)]
        terms = [W[i] * (theta[i] - theta[j]) for i in range(m) if i != j]
        ok = (_total(terms) <= 0) if terms else jnp.full_like(thr, True, bool)
        if not maximize:
            ok = ok & (_total(W) > 0)
        thr = jnp.minimum(thr, jnp.where(ok, theta[j], jnp.inf))
    thr = jax.lax.stop_gradient(materialize(thr))  # once, not once per rule that reads it
    return _divide_rules([jnp.where(inside(theta[i], thr), up[i], lo[i]) for i in range(m)])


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
    shape = jnp.broadcast_shapes(*(jnp.shape(a) for a in (theta_l, theta_r, w_lower, w_upper)))
    axis = axis % len(shape)
    rest = shape[:axis] + shape[axis + 1 :]
    # the strengths are scaled in their own shape, before they meet the consequents: rule
    # bases that share a firing interval (the three of Eq. 29 per axis) share its scale
    w_lower, w_upper = jnp.broadcast_arrays(w_lower, w_upper)
    w_axis = axis - (len(shape) - w_lower.ndim)
    if w_axis < 0 or w_lower.shape[w_axis] != shape[axis]:  # the rules broadcast too
        w_lower, w_upper, w_axis = (
            jnp.broadcast_to(w_lower, shape),
            jnp.broadcast_to(w_upper, shape),
            axis,
        )
    lo, up = _normalise_rules(unroll(w_lower, w_axis), unroll(w_upper, w_axis))
    lo, up = ([broadcast_unrolled(w, rest) for w in ws] for ws in (lo, up))
    tl, tr = (unroll(jnp.broadcast_to(a, shape), axis) for a in (theta_l, theta_r))
    if method == "nie_tan":
        xi_l = xi_r = _divide_rules([a + b for a, b in zip(lo, up, strict=True)])
    else:
        xi_l = _exact_rules(tl, lo, up, False)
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
