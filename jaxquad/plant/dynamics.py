"""Quadrotor plant of Nafia et al. (2018), Eq. 6 / Eq. 8.

Frames and conventions (stated once, here):

* Inertial frame E is z-up; gravity acts along -z (Eq. 6, ``z'' = -g + ...``).
* Euler angles are roll ``phi`` about x_b, pitch ``theta`` about y_b, yaw ``psi`` about z_b
  (Z-Y-X rotation, matrix R of Eq. 5).
* The state is the 12-vector ``[X, X']`` with ``X = [z, phi, theta, psi, x, y]`` (Eq. 8
  ordering; index ``i`` of the paper is index ``i - 1`` here). Units: m, rad, m/s, rad/s.
* Inputs ``u = [u1, u2, u3, u4]``: total thrust (N) and roll/pitch/yaw torques (N m), Eq. 7.

The plant is written for one quadrotor; batch it with ``jax.vmap`` from outside. All
physical constants are leaves of :class:`PlantParams`, so they can be traced, vmapped and
differentiated.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from jaxquad.numerics import fastmath as fm
from jaxquad.numerics.unrolled import unroll

__all__ = [
    "PlantParams",
    "accelerations",
    "acceleration_rows",
    "state_derivative",
    "rotor_inputs",
    "rotor_speeds_squared",
    "hover_thrust",
    "translational_inputs",
    "N_STATE",
]

N_STATE = 12


class PlantParams(NamedTuple):
    """Physical parameters of Table 1 (SI units). ``b``, ``c`` only serve Eq. 7."""

    m: Array | float = 2.8
    Ix: Array | float = 1.98e-2
    Iy: Array | float = 1.92e-2
    Iz: Array | float = 2.94e-2
    kx: Array | float = 0.24
    ky: Array | float = 0.24
    kz: Array | float = 0.24
    g: Array | float = 9.8
    L: Array | float = 0.25
    b: Array | float = 2.9842e-5
    c: Array | float = 3.2320e-7


def translational_inputs(phi: Array, theta: Array, psi: Array) -> tuple[Array, Array]:
    """The attitude terms u5, u6 of Eq. 6 (and of Eq. 9 with the actual angles)."""
    return _u56(*map(fm.sincos, (phi, theta, psi)))


def _u56(sc_phi, sc_theta, sc_psi) -> tuple[Array, Array]:
    (s_phi, c_phi), (s_theta, _), (s_psi, c_psi) = sc_phi, sc_theta, sc_psi
    u5 = c_phi * s_theta * c_psi + s_phi * s_psi
    u6 = c_phi * s_theta * s_psi - s_phi * c_psi
    return u5, u6


def accelerations(p: PlantParams, state: Array, u: Array, d: Array) -> Array:
    """Eq. 6: second derivatives ``X''`` (6,) for state (12,), inputs u (4,), disturbances d (6,).

    ``p`` holds the *true* (possibly time-varying) parameters at the evaluation time; drag
    enters as ``k / m(t)``.
    """
    return jnp.stack(acceleration_rows(p, unroll(state, 0), unroll(u, 0), unroll(d, 0)))


def acceleration_rows(p: PlantParams, x: list, u: list, d: list) -> list:
    """Eq. 6 on rows: :func:`accelerations` with the state, inputs and disturbances given
    as lists of their entries (each entry an array of the lane shape), returning the list of
    the six accelerations. The closed loop's RK4 step works on rows: elementwise work on a
    stacked (12, L) state is what XLA:CPU compiles to slow code
    (:mod:`jaxquad.numerics.fusion`)."""
    phi, theta, psi = x[1], x[2], x[3]
    dz, dphi, dtheta, dpsi, dx, dy = x[6:12]
    u1, u2, u3, u4 = u
    sc_phi, sc_theta, sc_psi = map(fm.sincos, (phi, theta, psi))
    u5, u6 = _u56(sc_phi, sc_theta, sc_psi)
    ddz = -p.g - p.kz / p.m * dz + sc_phi[1] * sc_theta[1] / p.m * u1 + d[0]
    ddphi = (p.Iy - p.Iz) / p.Ix * dpsi * dtheta + u2 / p.Ix + d[1]
    ddtheta = (p.Iz - p.Ix) / p.Iy * dpsi * dphi + u3 / p.Iy + d[2]
    ddpsi = (p.Ix - p.Iy) / p.Iz * dtheta * dphi + u4 / p.Iz + d[3]
    ddx = u1 / p.m * u5 - p.kx / p.m * dx + d[4]
    ddy = u1 / p.m * u6 - p.ky / p.m * dy + d[5]
    return [ddz, ddphi, ddtheta, ddpsi, ddx, ddy]


def state_derivative(p: PlantParams, state: Array, u: Array, d: Array) -> Array:
    """First-order form of Eq. 6: ``d/dt [X, X'] = [X', X'']`` (12,)."""
    return jnp.concatenate([state[6:], accelerations(p, state, u, d)])


def hover_thrust(p: PlantParams) -> Array:
    """Thrust that balances gravity at level attitude and rest: ``m g``."""
    return jnp.asarray(p.m) * p.g


def rotor_inputs(p: PlantParams, omega_sq: Array) -> Array:
    """Eq. 7: inputs ``u1..u4`` from squared rotor speeds ``omega_i^2`` (4,)."""
    w1, w2, w3, w4 = omega_sq[0], omega_sq[1], omega_sq[2], omega_sq[3]
    return jnp.stack(
        [
            p.b * (w1 + w2 + w3 + w4),
            p.L * p.b * (w4 - w2),
            p.L * p.b * (w1 - w3),
            p.c * (w2 + w4 - w1 - w3),
        ]
    )


def rotor_speeds_squared(p: PlantParams, u: Array) -> Array:
    """Inverse of Eq. 7: squared rotor speeds (4,) that realise ``u1..u4``.

    Negative entries mean the demanded inputs are not realisable by real rotors.
    """
    u1, u2, u3, u4 = u[0], u[1], u[2], u[3]
    a = u1 / (4 * p.b)
    r = u2 / (2 * p.L * p.b)
    q = u3 / (2 * p.L * p.b)
    y = u4 / (4 * p.c)
    return jnp.stack([a + q - y, a - r + y, a - q - y, a + r + y])
