"""Reference trajectory of Section 5 and the attitude inversion of Eq. 10."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from jaxquad.numerics import fastmath as fm

__all__ = [
    "HelixReference",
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


class HelixReference(NamedTuple):
    """``z_d = z0 + climb t``, ``psi_d = psi``, ``x_d = r cos(w t)``, ``y_d = r sin(w t)``."""

    z0: Array
    climb: Array
    radius: Array
    omega: Array
    psi: Array


def default_reference(dtype=jnp.float32) -> HelixReference:
    """Section 5: z_d = 0.5 + t/7, psi_d = 0, x_d = 2 cos(pi t/20), y_d = 2 sin(pi t/20)."""
    a = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    return HelixReference(
        z0=a(0.5), climb=a(1 / 7), radius=a(2.0), omega=a(jnp.pi / 20), psi=a(0.0)
    )


def initial_state(dtype=jnp.float32) -> Array:
    """The Section 5 initial state (12,): X(0) = [0.4, 0, 0, 0.2, 1.8, 0.2], zero rates."""
    return jnp.concatenate([jnp.asarray(INITIAL_X, dtype), jnp.zeros(6, dtype)])


def reference(ref: HelixReference, t: Array) -> tuple[Array, Array, Array]:
    """Desired X_d, X_d', X_d'' (each (6,), Eq. 8 order) at time t, analytic derivatives.

    The phi and theta entries are zero: they are produced by Eq. 10 inside the controller.
    """
    t = jnp.asarray(t, ref.radius.dtype)
    s, c = fm.sincos(ref.omega * t)
    r, w = ref.radius, ref.omega
    zero = jnp.zeros_like(r * t)  # per-lane shape when the reference has a lane axis
    pos = jnp.stack([ref.z0 + ref.climb * t, zero, zero, ref.psi + zero, r * c, r * s])
    vel = jnp.stack([ref.climb + zero, zero, zero, zero, -r * w * s, r * w * c])
    acc = jnp.stack([zero, zero, zero, zero, -r * w**2 * c, -r * w**2 * s])
    return pos, vel, acc


def reference_state(ref: HelixReference, t: Array) -> Array:
    """``X_ref(t) = [X_d, X_d']`` (12,) of the helix (phi, theta entries zero)."""
    pos, vel, _ = reference(ref, t)
    return jnp.concatenate([pos, vel])


def reference_increment(ref: HelixReference, t: Array, dt: Array) -> Array:
    """``X_ref(t + dt) - X_ref(t)`` (12,), computed without cancellation.

    The circle's differences use ``cos a - cos b = -2 sin((a - b)/2) sin((a + b)/2)`` (and
    likewise for sine), so each entry is accurate to a few ulps of the *increment* (~3e-4 m
    per ms), not of the position (metres): the rollout's shifted frame relies on it.
    """
    t = jnp.asarray(t, ref.radius.dtype)
    r, w = ref.radius, ref.omega
    half = fm.sin(0.5 * w * dt)
    s_mid, c_mid = fm.sincos(w * (t + 0.5 * dt))
    zero = jnp.zeros_like(r * t)
    dc, ds = -2 * half * s_mid, 2 * half * c_mid  # cos(w t) and sin(w t) increments
    dpos = jnp.stack([ref.climb * dt + zero, zero, zero, zero, r * dc, r * ds])
    dvel = jnp.stack([zero, zero, zero, zero, -r * w * ds, r * w * dc])
    return jnp.concatenate([dpos, dvel])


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
