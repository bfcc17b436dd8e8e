"""References in closed form, built with ``jax.numpy`` (so the builders trace: a ``vmap`` over
a radius or a period builds a batch of references): hover, set-point steps, circle / helix
with yaw rate, lemniscate. Each returns a
:class:`~jaxquad.plant.references.general.PolyHarmonicReference`.

Points are ``[x, y, z, psi]`` (m, m, m, rad); times in s.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from jax import Array

from jaxquad.plant.references.general import PolyHarmonicReference
from jaxquad.plant.references.helix import HelixReference

__all__ = [
    "hover", "steps", "circle", "lemniscate", "as_general", "axes_of_points", "MIN_JERK",
    "MIN_JERK_MID",
]  # fmt: skip

#: the minimum-jerk (quintic) blend s(u) = 10 u^3 - 15 u^4 + 6 u^5 on [0, 1]: its Taylor
#: coefficients s^(j)(0) (s(1) = 1, s'(1) = s''(1) = 0: the blend is C2 at both ends) ...
MIN_JERK = (0.0, 0.0, 0.0, 60.0, -360.0, 720.0)
#: ... and s^(j)(1/2): the second half of a blend is its own segment, expanded at the
#: midpoint (from u = 0, the Taylor sums of X_d' cancel 64-fold near u = 1, which cost 18
#: ulps in the float32 increment; from the midpoint at most 4-fold)
MIN_JERK_MID = (0.5, 1.875, 0.0, -30.0, 0.0, 720.0)


def axes_of_points(p) -> Array:
    """Points ``(..., 4)`` ``[x, y, z, psi]`` -> ``(4, ...)`` in the axis order z, psi, x, y."""
    p = jnp.asarray(p)
    return jnp.stack([p[..., 2], p[..., 3], p[..., 0], p[..., 1]])


def _no_harmonics(dtype) -> tuple[Array, Array, Array]:
    return jnp.zeros((0,), dtype), jnp.zeros((4, 0), dtype), jnp.zeros((4, 0), dtype)


def hover(x=0.0, y=0.0, z=1.0, psi=0.0, dtype=jnp.float32) -> PolyHarmonicReference:
    """Hold the point ``(x, y, z)`` at yaw ``psi``: X_d constant, X_d' = X_d'' = 0."""
    c = axes_of_points(jnp.stack([jnp.asarray(v, dtype) for v in (x, y, z, psi)]))
    return PolyHarmonicReference(jnp.zeros((1,), dtype), c[:, None, None], *_no_harmonics(dtype))


def steps(points, times, blend=2.0, dtype=jnp.float32) -> PolyHarmonicReference:
    """Set-points ``points`` (n, 4) commanded at ``times`` (n,): point 0 from the start, and
    from ``times[i]`` a minimum-jerk blend of ``blend`` s (a scalar or (n - 1,)) from point
    i - 1 to point i, ``p = p_{i-1} + (p_i - p_{i-1}) s((t - times[i]) / blend)`` with
    :data:`MIN_JERK`: X_d'' is continuous (the jerk steps). The caller keeps
    ``times[i] + blend <= times[i + 1]`` (the configuration checks it). 3n - 2 segments
    of degree 5: hold, blend (two halves, :data:`MIN_JERK_MID`), hold, ..., hold."""
    p = axes_of_points(jnp.asarray(points, dtype))  # (4, n)
    times = jnp.asarray(times, dtype)
    n = times.shape[0]
    tau = jnp.broadcast_to(jnp.asarray(blend, dtype), (n - 1,))
    zero = jnp.zeros((4, n), dtype)
    hold = jnp.stack([p] + [zero] * 5, axis=-1)  # (4, n, 6)
    delta = p[:, 1:] - p[:, :-1]  # (4, n - 1)

    def half(taylor):  # (4, n - 1, 6): p_{i-1} + delta s, derivatives in t
        rest = [delta * (s / tau**j) for j, s in enumerate(taylor) if j]
        return jnp.stack([p[:, :-1] + taylor[0] * delta] + rest, axis=-1)

    # interleave: hold 0, blend 1 (two halves), hold 1, blend 2, ...
    legs = jnp.stack([half(MIN_JERK), half(MIN_JERK_MID), hold[:, 1:]], axis=2)
    coef = jnp.concatenate([hold[:, :1], legs.reshape(4, 3 * (n - 1), 6)], axis=1)
    starts = jnp.stack([times[1:], times[1:] + 0.5 * tau, times[1:] + tau], axis=1)
    knots = jnp.concatenate([times[:1], starts.reshape(-1)])
    return PolyHarmonicReference(knots, coef, *_no_harmonics(dtype))


def _linear_plus(base, rate, omega, cos_amp, sin_amp, dtype) -> PolyHarmonicReference:
    """``base + rate t`` (both (4,), axes z, psi, x, y) plus harmonics (one segment, D = 1)."""
    a = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    coef = jnp.stack([jnp.stack([a(b) for b in base]), jnp.stack([a(r) for r in rate])], -1)
    return PolyHarmonicReference(jnp.zeros((1,), dtype), coef[:, None], a(omega), a(cos_amp),
                                 a(sin_amp))  # fmt: skip


def circle(
    center=(0.0, 0.0),
    radius=2.0,
    period=40.0,
    z0=0.5,
    climb=0.0,
    psi=0.0,
    yaw_rate=0.0,
    phase=0.0,
    clockwise: bool = False,
    dtype=jnp.float32,
) -> PolyHarmonicReference:
    """``x = cx + r cos(w t + phase)``, ``y = cy + r sin(w t + phase)``, ``w = +-2 pi /
    period`` (clockwise: minus), ``z = z0 + climb t``, ``psi = psi + yaw_rate t``: a circle,
    or a helix when ``climb != 0``."""
    w = (-1.0 if clockwise else 1.0) * 2 * math.pi / jnp.asarray(period, dtype)
    r, ph = jnp.asarray(radius, dtype), jnp.asarray(phase, dtype)
    rc, rs = r * jnp.cos(ph), r * jnp.sin(ph)
    zero = jnp.zeros_like(rc)
    cos_amp = jnp.stack([zero, zero, rc, rs])[:, None]
    sin_amp = jnp.stack([zero, zero, -rs, rc])[:, None]
    base = (z0, psi, center[0], center[1])
    return _linear_plus(base, (climb, yaw_rate, 0.0, 0.0), w[None], cos_amp, sin_amp, dtype)


def lemniscate(
    center=(0.0, 0.0),
    a=2.0,
    b=2.0,
    period=40.0,
    z0=0.5,
    climb=0.0,
    psi=0.0,
    yaw_rate=0.0,
    dtype=jnp.float32,
) -> PolyHarmonicReference:
    """The figure-eight of Gerono: ``x = cx + a sin(w t)``, ``y = cy + (b / 2) sin(2 w t)``,
    ``w = 2 pi / period``, ``z = z0 + climb t``, ``psi = psi + yaw_rate t``."""
    w = 2 * math.pi / jnp.asarray(period, dtype)
    a, b = jnp.asarray(a, dtype), jnp.asarray(b, dtype)
    zero = jnp.zeros_like(a)
    sin_amp = jnp.stack([jnp.stack([zero, zero]), jnp.stack([zero, zero]),
                         jnp.stack([a, zero]), jnp.stack([zero, 0.5 * b])])  # fmt: skip
    base = (z0, psi, center[0], center[1])
    return _linear_plus(
        base, (climb, yaw_rate, 0.0, 0.0), jnp.stack([w, 2 * w]), sin_amp * 0, sin_amp, dtype
    )


def as_general(ref) -> PolyHarmonicReference:
    """A :class:`~jaxquad.plant.references.helix.HelixReference` in the general form (one
    segment, one harmonic: the same trajectory, evaluated to rounding, not bit for bit, as
    the closed form), so it can be stacked with other kinds; any other reference as it is."""
    if not isinstance(ref, HelixReference):
        return ref
    r, zero = ref.radius, jnp.zeros_like(ref.radius)
    cos_amp = jnp.stack([zero, zero, r, zero])[:, None]
    sin_amp = jnp.stack([zero, zero, zero, r])[:, None]
    base, rate = (ref.z0, ref.psi, zero, zero), (ref.climb, zero, zero, zero)
    return _linear_plus(base, rate, ref.omega[None], cos_amp, sin_amp, r.dtype)
