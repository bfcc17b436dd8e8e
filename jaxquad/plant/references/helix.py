"""The Section 5 helix: ``z_d = z0 + climb t``, ``psi_d = psi``, ``x_d = r cos(w t)``,
``y_d = r sin(w t)`` (the paper's reference and the default of every rollout)."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from jaxquad.numerics import fastmath as fm

__all__ = ["HelixReference", "default_reference", "reference", "reference_increment"]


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
