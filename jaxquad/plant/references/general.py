"""The general reference every kind but the helix maps to: per axis (z, psi, x, y) a piecewise
polynomial (:mod:`~jaxquad.plant.references.poly`) plus a sum of harmonics
(:mod:`~jaxquad.plant.references.harmonic`).

One pytree type for hover, set-point steps, circles, lemniscates, waypoint paths and
sampled trajectories, so one batch may mix missions (:func:`pad`, :func:`stack`): only the
shapes (segments K, degree D, harmonics H) are static, every number is a traced leaf.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from jaxquad.numerics.fusion import materialize
from jaxquad.numerics.unrolled import unroll
from jaxquad.plant.references import harmonic, poly

__all__ = [
    "AXES", "PolyHarmonicReference", "reference", "reference_increment", "pad", "stack",
]  # fmt: skip

#: the axes of the general form, and their entries in the Eq. 8 order [z, phi, theta, psi, x, y]
AXES = ("z", "psi", "x", "y")


class PolyHarmonicReference(NamedTuple):
    """``X_d,a(t) = p_a(t) + sum_h cos_amp[a, h] cos(omega_h t) + sin_amp[a, h] sin(omega_h t)``
    for the axes a = z, psi, x, y (:data:`AXES`); phi_d, theta_d come from Eq. 10.

    ``knots`` (K,) s and ``coef`` (4, K, D + 1): the piecewise polynomial in Taylor form
    (:mod:`~jaxquad.plant.references.poly`); ``omega`` (H,) rad/s, ``cos_amp`` and
    ``sin_amp`` (4, H) m or rad.
    """

    knots: Array
    coef: Array
    omega: Array
    cos_amp: Array
    sin_amp: Array


def _eq8(a: list[Array]) -> Array:
    """(z, psi, x, y) -> the Eq. 8 order with zero phi, theta entries: (6, *lanes)."""
    zero = jnp.zeros_like(a[0])
    return jnp.stack([a[0], zero, zero, a[1], a[2], a[3]])


def _coefs(ref: PolyHarmonicReference, k: Array) -> list[Array]:
    """The Taylor coefficients of segment ``k``: D + 1 arrays (4, *lanes), looked up once
    and stored (:mod:`jaxquad.numerics.fusion`: else every consumer redoes the selects)."""
    return unroll(materialize(poly.take(ref.coef, k, 1)), 1)


def _segment(ref: PolyHarmonicReference, t: Array) -> tuple[Array, Array]:
    """The segment of ``t`` and its start, stored: else each of the 4 (D + 1) entries of a
    coefficient lookup redoes the K comparisons (:mod:`jaxquad.numerics.fusion`; measured
    on 1024 lanes, 13 segments of degree 5, the reference alone: 543 -> 308 ns per
    env-step)."""
    k = poly.segment(ref.knots, t)
    k = materialize(k.astype(ref.coef.dtype)).astype(jnp.int32)  # exact: K < 2**24
    return k, materialize(poly.take(ref.knots, k, 0))


def _at(ref: PolyHarmonicReference, t: Array):
    """The segment of t and the polynomial's derivatives at t (shared by :func:`reference`
    and :func:`reference_increment`, so XLA computes them once per step; stored)."""
    k, start = _segment(ref, t)
    return k, [materialize(d) for d in poly.derivatives(_coefs(ref, k), t - start)]


def reference(ref: PolyHarmonicReference, t: Array) -> tuple[Array, Array, Array]:
    """X_d, X_d', X_d'' (each (6,), Eq. 8 order) at time t, analytic derivatives."""
    t = jnp.asarray(t, ref.coef.dtype)
    return values(ref, t, _at(ref, t)[1])


def values(ref, t: Array, d: list[Array]) -> tuple[Array, Array, Array]:
    """X_d, X_d', X_d'' from the polynomial's derivatives ``d`` at t (``poly.derivatives``)
    and ``ref``'s harmonics (any pytree with ``omega``, ``cos_amp``, ``sin_amp``)."""
    zero = jnp.zeros_like(d[0])
    p = [d[0], d[1] if len(d) > 1 else zero, d[2] if len(d) > 2 else zero]
    if ref.omega.shape[0]:
        h = harmonic.values(ref.omega, ref.cos_amp, ref.sin_amp, t)
        p = [a + b for a, b in zip(p, h, strict=True)]
    pos, vel, acc = (_eq8(unroll(materialize(a), 0)) for a in p)
    return pos, vel, acc


def reference_increment(ref: PolyHarmonicReference, t: Array, dt: Array) -> Array:
    """``X_ref(t + dt) - X_ref(t)`` (12,) without cancellation, accurate to ulps of the
    increment.

    Within a segment, the Taylor sums of :func:`~jaxquad.plant.references.poly.increment`
    at t. When ``t + dt`` lies in a later segment j, the step is split at ``knots[j]``:
    segment i from t to the knot, segment j from the knot to ``t + dt``: exact when the step
    crosses one knot. (If it crosses more, segment i stands for the ones in between, off by
    about the jump of the jerk times ``dt^3 / 6``: the configuration keeps every segment at
    least one step long, :func:`jaxquad.config.reference.check_step`.) The harmonics as the
    helix's.
    """
    t = jnp.asarray(t, ref.coef.dtype)
    i, d = _at(ref, t)
    if ref.knots.shape[0] == 1:
        dp, dv = poly.increment(d, dt)
    else:
        j, kj = _segment(ref, t + dt)
        dp, dv = split_increment(d, _coefs(ref, j), j != i, kj, t, dt)
    return finish_increment(ref, t, dt, dp, dv)


def split_increment(d, coefs_j, crossed, kj, t, dt) -> tuple[Array, Array]:
    """The polynomial's increments over [t, t + dt] from its derivatives ``d`` at t:
    where ``crossed``, split at the knot ``kj``, the rest from ``kj`` on segment j's
    Taylor coefficients ``coefs_j``."""
    h1 = jnp.where(crossed, kj - t, dt)
    h2 = jnp.where(crossed, (t - kj) + dt, jnp.zeros_like(h1))
    dp1, dv1 = poly.increment(d, h1)
    dp2, dv2 = poly.increment(coefs_j, h2)
    return dp1 + dp2, dv1 + dv2


def finish_increment(ref, t, dt, dp, dv) -> Array:
    """The polynomial's increments ``dp``, ``dv`` (4, *lanes) plus the harmonics' of
    ``ref``, as the (12,) increment of ``X_ref``."""
    if ref.omega.shape[0]:
        hp, hv = harmonic.increment(ref.omega, ref.cos_amp, ref.sin_amp, t, dt)
        dp, dv = dp + hp, dv + hv
    dp, dv = materialize(dp), materialize(dv)
    return jnp.concatenate([_eq8(unroll(dp, 0)), _eq8(unroll(dv, 0))])


def pad(ref: PolyHarmonicReference, segments: int, degree: int, harmonics: int):
    """``ref`` with more segments (knots +inf), a higher degree and more harmonics (zero
    coefficients): the same trajectory, evaluated to the same values (the extra terms are
    exact zeros), in the shapes another reference of a batch has. Unbatched leaves."""
    k, d1, h = ref.knots.shape[0], ref.coef.shape[2], ref.omega.shape[0]
    if segments < k or degree + 1 < d1 or harmonics < h:
        raise ValueError(
            f"pad: the reference has {k} segments, degree {d1 - 1}, {h} harmonics; cannot pad "
            f"to {segments}, {degree}, {harmonics}"
        )
    inf = jnp.full((segments - k,), jnp.inf, ref.knots.dtype)
    return PolyHarmonicReference(
        knots=jnp.concatenate([ref.knots, inf]),
        coef=jnp.pad(ref.coef, ((0, 0), (0, segments - k), (0, degree + 1 - d1))),
        omega=jnp.pad(ref.omega, (0, harmonics - h)),
        cos_amp=jnp.pad(ref.cos_amp, ((0, 0), (0, harmonics - h))),
        sin_amp=jnp.pad(ref.sin_amp, ((0, 0), (0, harmonics - h))),
    )


def stack(refs) -> PolyHarmonicReference:
    """Unbatched references of any kinds, padded to common shapes (:func:`pad`) and stacked
    on a new leading axis: per-run references of one batch (e.g. ``scenario_sets``)."""
    refs = list(refs)
    k = max(r.knots.shape[0] for r in refs)
    d = max(r.coef.shape[2] for r in refs) - 1
    h = max(r.omega.shape[0] for r in refs)
    return jax.tree.map(lambda *a: jnp.stack(a), *(pad(r, k, d, h) for r in refs))
