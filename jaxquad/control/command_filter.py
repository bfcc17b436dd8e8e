"""Second-order command filter for the desired roll and pitch of Eq. 10.

The attitude loops need phi_d', phi_d'', theta_d', theta_d''. Rather than differentiating the
(possibly saturated, noisy) Eq. 10 output, phi_d and theta_d drive a critically damped
second-order filter ``c'' = omega^2 (cmd - c) - 2 zeta omega c'`` whose state ``(c, c')`` and
acceleration are the attitude references. The state (2, 2) is ``[[phi_c, phi_c'],
[theta_c, theta_c']]``; it starts at the initial attitude with zero rate and is advanced by
semi-implicit Euler with the controller's step. ``omega`` and ``zeta`` are design fields.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

__all__ = ["filter_init", "filter_accel", "filter_advance"]


def filter_init(X: Array) -> Array:
    """Filter state (2, 2) at the initial roll and pitch of ``X`` with zero rates."""
    return jnp.stack([jnp.stack([X[1], X[7] * 0]), jnp.stack([X[2], X[8] * 0])])


def filter_accel(cf: Array, cmd: Array, omega: Array, zeta: Array) -> Array:
    """Filter acceleration (2,) for the commands ``cmd = [phi_d, theta_d]``."""
    return omega**2 * (cmd - cf[:, 0]) - 2 * zeta * omega * cf[:, 1]


def filter_advance(cf: Array, acc: Array, dt: Array) -> Array:
    """One semi-implicit Euler step of the filter state."""
    rate = cf[:, 1] + dt * acc
    return jnp.stack([cf[:, 0] + dt * rate, rate], axis=1)
