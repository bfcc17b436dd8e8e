"""Sums of harmonics ``sum_h a_h cos(w_h t) + b_h sin(w_h t)`` per axis: values, analytic
derivatives and increments without cancellation.

``omega`` (H, *lanes) rad/s; ``cos_amp``, ``sin_amp`` (A, H, *lanes), per axis and harmonic.
The increments use ``cos a - cos b = -2 sin((a - b)/2) sin((a + b)/2)`` and
``sin a - sin b = 2 sin((a - b)/2) cos((a + b)/2)``, as the helix does
(:func:`~jaxquad.plant.references.helix.reference_increment`).
"""

from __future__ import annotations

from jax import Array

from jaxquad.numerics import fastmath as fm
from jaxquad.numerics.fusion import materialize
from jaxquad.numerics.unrolled import unroll

__all__ = ["values", "increment"]


def values(omega: Array, cos_amp: Array, sin_amp: Array, t: Array):
    """The sums and their first two time derivatives at ``t``, each (A, *lanes)."""
    pos = vel = acc = 0.0
    for w, a, b in zip(unroll(omega, 0), unroll(cos_amp, 1), unroll(sin_amp, 1), strict=True):
        s, c = (materialize(x) for x in fm.sincos(w * t))  # stored: read by 3 sums
        pos = pos + (a * c + b * s)
        vel = vel + w * (b * c - a * s)
        acc = acc - w**2 * (a * c + b * s)
    return pos, vel, acc


def increment(omega: Array, cos_amp: Array, sin_amp: Array, t: Array, dt: Array):
    """``f(t + dt) - f(t)`` and ``f'(t + dt) - f'(t)`` of the sums, each (A, *lanes),
    accurate to ulps of the increment."""
    dpos = dvel = 0.0
    for w, a, b in zip(unroll(omega, 0), unroll(cos_amp, 1), unroll(sin_amp, 1), strict=True):
        half = fm.sin(0.5 * w * dt)
        s_mid, c_mid = fm.sincos(w * (t + 0.5 * dt))
        # cos(w t) and sin(w t) increments, stored: read by both sums
        dc, ds = materialize(-2 * half * s_mid), materialize(2 * half * c_mid)
        dpos = dpos + (a * dc + b * ds)
        dvel = dvel + w * (b * dc - a * ds)
    return dpos, dvel
