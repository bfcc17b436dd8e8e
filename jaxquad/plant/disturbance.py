"""Disturbances d1..d6 and time-varying mass/inertia of Section 5.

Section 5 of the paper prints::

    d1 = 1.5 sin(t/2)          d4 = 1.5 sin(t/2) - 0.15 psi
    d2 = D(t) - 0.15 phi       d5 = D(t)
    d3 = D(t) - 0.15 theta     d6 = D(t)
    m(t) = m + 1.2 sin t,  Ix(t) = Ix + 0.7e-2 sin t,  Iy(t) = Iy + 0.7e-2 sin t,
    Iz(t) = Iz + 1e-2 sin t

``D(t)`` is only drawn (Figure 3). It is data here: a sum of sinusoids plus "1-cosine"
discrete gusts, whose amplitudes, frequencies, phases, onset times and durations are leaves of
:class:`Disturbance`, so families of disturbances can be drawn from a seed and vmapped. The
default (:func:`default_disturbance`) is documented in the README and bounded by 1.5.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from jaxquad.numerics import fastmath as fm
from jaxquad.numerics.fusion import materialize
from jaxquad.numerics.unrolled import axis_sum, unroll
from jaxquad.plant.dynamics import PlantParams

__all__ = [
    "Disturbance",
    "Variation",
    "default_disturbance",
    "default_variation",
    "gust_signal",
    "disturbances",
    "disturbance_rows",
    "time_terms",
    "true_params",
]


class Disturbance(NamedTuple):
    """Parameters of d1..d6. Shapes: sinusoid slots (K,), gust slots (G,), others as noted."""

    sin_amp: Array  # (K,) amplitudes of the turbulence sinusoids of D(t)
    sin_freq: Array  # (K,) rad/s
    sin_phase: Array  # (K,) rad
    gust_t0: Array  # (G,) onset times of 1-cosine gusts, s
    gust_dur: Array  # (G,) durations, s (> 0)
    gust_amp: Array  # (G,) peak values
    d14_amp: Array  # (2,) amplitudes of the sinusoids of d1 and d4
    d14_freq: Array  # (2,) rad/s
    d14_phase: Array  # (2,) rad
    damping: Array  # (3,) attitude-proportional terms of d2, d3, d4 (0.15 each)


class Variation(NamedTuple):
    """Time-varying true parameters: ``p(t) = p + amp * sin(freq * t + phase)``."""

    dm_amp: Array  # kg
    dI_amp: Array  # (3,) kg m^2, for Ix, Iy, Iz
    freq: Array  # rad/s
    phase: Array  # rad


def default_variation(dtype=jnp.float32) -> Variation:
    """Section 5: dm = 1.2 sin t, dIx = dIy = 0.7e-2 sin t, dIz = 1e-2 sin t."""
    return Variation(
        dm_amp=jnp.asarray(1.2, dtype),
        dI_amp=jnp.asarray([0.7e-2, 0.7e-2, 1.0e-2], dtype),
        freq=jnp.asarray(1.0, dtype),
        phase=jnp.asarray(0.0, dtype),
    )


def default_disturbance(dtype=jnp.float32) -> Disturbance:
    """The documented default D(t) (|D| <= 1.4) and the printed d1, d4 and damping terms.

    ``D(t) = 0.4 sin(0.5 t) + 0.25 sin(1.3 t + 1) + 0.15 sin(3.1 t + 2)`` plus four
    1-cosine gusts of peak 0.6, -0.5, 0.6, -0.4 starting at 8, 27, 46, 63 s and lasting
    3, 2, 4, 2.5 s.
    """
    a = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    return Disturbance(
        sin_amp=a([0.4, 0.25, 0.15]),
        sin_freq=a([0.5, 1.3, 3.1]),
        sin_phase=a([0.0, 1.0, 2.0]),
        gust_t0=a([8.0, 27.0, 46.0, 63.0]),
        gust_dur=a([3.0, 2.0, 4.0, 2.5]),
        gust_amp=a([0.6, -0.5, 0.6, -0.4]),
        d14_amp=a([1.5, 1.5]),
        d14_freq=a([0.5, 0.5]),
        d14_phase=a([0.0, 0.0]),
        damping=a([0.15, 0.15, 0.15]),
    )


def gust_signal(dist: Disturbance, t: Array) -> Array:
    """D(t): sum of sinusoids plus 1-cosine gusts ``A/2 (1 - cos(2 pi (t - t0) / T))``."""
    turb = axis_sum(dist.sin_amp * fm.sin(dist.sin_freq * t + dist.sin_phase), 0)
    tau = (t - dist.gust_t0) / dist.gust_dur
    inside = (tau >= 0) & (tau <= 1)
    gust = jnp.where(inside, 0.5 * dist.gust_amp * (1 - fm.cos(2 * jnp.pi * tau)), 0.0)
    return turb + axis_sum(gust, 0)


def disturbances(dist: Disturbance, t: Array, state: Array) -> Array:
    """d1..d6 of Section 5 at time t for state (12,); returns (6,)."""
    return jnp.stack(disturbance_rows(dist, t, unroll(state[1:4], 0)))


def disturbance_rows(dist: Disturbance, t: Array, att: list, terms=None) -> list:
    """:func:`disturbances` on rows: ``att`` is ``[phi, theta, psi]`` (arrays of the lane
    shape); returns the list d1..d6. ``terms``: :func:`time_terms` of ``t`` if already
    computed (the RK4 midpoint stages share them)."""
    D, s14 = time_terms(dist, t) if terms is None else terms
    damping = [dist.damping[i] * att[i] for i in range(3)]
    return [s14[0], D - damping[0], D - damping[1], s14[1] - damping[2], D, D]


def time_terms(dist: Disturbance, t: Array) -> tuple[Array, Array]:
    """The parts of d1..d6 that depend on t only: ``D(t)`` and the sinusoids of d1, d4 (2,),
    each stored once for the six entries (:mod:`jaxquad.numerics.fusion`)."""
    D = materialize(gust_signal(dist, t))
    return D, materialize(dist.d14_amp * fm.sin(dist.d14_freq * t + dist.d14_phase))


def true_params(nominal: PlantParams, var: Variation, t: Array) -> PlantParams:
    """Plant parameters at time t: Table 1 values plus the Section 5 variations (each stored
    once: Eq. 6 reads them in several places, :mod:`jaxquad.numerics.fusion`)."""
    s = fm.sin(var.freq * t + var.phase)
    dI = var.dI_amp * s
    return nominal._replace(
        m=materialize(nominal.m + var.dm_amp * s),
        Ix=materialize(nominal.Ix + dI[0]),
        Iy=materialize(nominal.Iy + dI[1]),
        Iz=materialize(nominal.Iz + dI[2]),
    )
