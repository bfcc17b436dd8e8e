"""The reference of a rollout, X(0) of Section 5 and the attitude inversion of Eq. 10.

The reference kinds (the Section 5 helix, hover, steps, circle, lemniscate, waypoints,
sampled) live in :mod:`jaxquad.plant.references`; their type-dispatched :func:`reference`,
:func:`reference_state` and :func:`reference_increment` are re-exported here.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from jaxquad.numerics import fastmath as fm
from jaxquad.plant.references import (
    HelixReference,
    Reference,
    default_reference,
    reference,
    reference_increment,
    reference_state,
)

__all__ = [
    "HelixReference",
    "Reference",
    "default_reference",
    "reference",
    "reference_state",
    "reference_increment",
    "desired_attitude",
    "safe_arcsin",
    "INITIAL_X",
    "initial_state",
]

#: X(0) of Section 5 in the Eq. 8 order [z, phi, theta, psi, x, y]; the rates start at zero.
INITIAL_X = (0.4, 0.0, 0.0, 0.2, 1.8, 0.2)


def initial_state(dtype=jnp.float32) -> Array:
    """The Section 5 initial state (12,): X(0) = [0.4, 0, 0, 0.2, 1.8, 0.2], zero rates."""
    return jnp.concatenate([jnp.asarray(INITIAL_X, dtype), jnp.zeros(6, dtype)])


def safe_arcsin(a: Array) -> tuple[Array, Array]:
    """``arcsin(clip(a, -lim, lim))``, ``lim = 1 - 1e-6``, with finite gradients everywhere,
    and the saturation flag ``|a| >= lim``.

    Where ``|a| >= lim`` the value is ``sign(a) * arcsin(lim)`` with zero gradient
    (double-``where``), so neither values nor gradients become NaN at or beyond ``|a| = 1``;
    the flag is true exactly where the value is clipped (the saturation count of Eq. 10).
    """
    lim = jnp.asarray(1 - 1e-6, a.dtype)
    saturated = jnp.abs(a) >= lim
    inside = jnp.abs(a) < lim
    a_safe = jnp.where(inside, a, 0.0)
    return jnp.where(inside, fm.asin(a_safe), jnp.sign(a) * fm.asin(lim)), saturated


def desired_attitude(u5: Array, u6: Array, psi: Array) -> tuple[Array, Array, Array]:
    """Eq. 10: desired roll and pitch from the virtual controls u5, u6 and the yaw psi.

    ``phi_d = arcsin(u5 sin psi - u6 cos psi)``,
    ``theta_d = arcsin((u5 cos psi + u6 sin psi) / cos phi_d)``; each arcsin argument is
    clipped to ``[-(1 - 1e-6), 1 - 1e-6]`` (:func:`safe_arcsin`). Returns ``(phi_d, theta_d,
    saturated)`` where ``saturated`` is true if either argument was clipped.
    """
    s_psi, c_psi = fm.sincos(psi)
    phi_d, sat_phi = safe_arcsin(u5 * s_psi - u6 * c_psi)
    theta_d, sat_theta = safe_arcsin((u5 * c_psi + u6 * s_psi) / fm.cos(phi_d))
    return phi_d, theta_d, sat_phi | sat_theta
