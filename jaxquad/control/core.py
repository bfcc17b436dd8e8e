"""The certainty-equivalence skeleton shared by PTCM (Eq. 31) and CMTC (Eq. 38).

One control step, for plant state ``X`` (12,) at time ``t``:

1. errors ``e = X_d - X`` (Eq. 14); phi_d, theta_d and their rates come from the command
   filter state (:mod:`jaxquad.control.command_filter`);
2. approximators f_hat (Eq. 11, IT2 or type-1), g1_hat (Eq. 11) and g2..g6 (Eq. 12);
3. the controller's robust term U (u_sm_hat for PTCM, v_ST for CMTC) -> numerators
   ``n_i = X_d_i'' - f_hat_i + lambda_i e_i' - U_i``;
4. z loop ``u1 = n1 / g1_hat``; x/y loops ``u5 = n5 / (theta_g5 u1)``, ``u6`` likewise;
   Eq. 10 -> phi_d, theta_d -> command filter acceleration (the attitude feedforward);
   attitude loops ``u2..u4 = n / theta_g``;
5. adaptation laws of Eq. 20, one explicit Euler step (compensated sums).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxquad.control.command_filter import filter_accel, filter_advance
from jaxquad.control.params import FuzzyDesign
from jaxquad.control.sliding import latch_tr, safe_divide, sliding_surface
from jaxquad.fuzzy import IT2Gaussian, gaussian, it2_gaussian, type_reduce_basis
from jaxquad.fuzzy import weighted_average_basis as t1_basis
from jaxquad.numerics import compensated
from jaxquad.numerics.fusion import materialize
from jaxquad.numerics.unrolled import axis_sum
from jaxquad.plant.reference import Reference, desired_attitude, reference

__all__ = [
    "Controller",
    "Adaptive",
    "init_adaptive",
    "Errors",
    "errors",
    "surfaces",
    "Approx",
    "approximate",
    "allocate",
    "adapt_rates",
    "euler",
    "step_aux",
]

# inputs of the two-input f_hat of phi, theta, psi (Section 5): (e3', e4'), (e2', e4'), (e2', e3')
# (NumPy index tables: importing the module creates no device array)
_PAIR_A = np.array([2, 1, 1])
_PAIR_B = np.array([3, 3, 2])
_SINGLE = np.array([0, 4, 5])  # axes of the one-input f_hat: z, x, y
_ATT = np.array([1, 2, 3])


@dataclasses.dataclass(frozen=True)
class Controller:
    """A controller as a pair of pure functions (optax-style): ``init(params, x0) -> state``,
    ``step(params, state, X, t, ref, dt) -> (u, state, aux)``.

    Compared and hashed by value: ``name`` and the static build ``options`` (``((key,
    value), ...)``, e.g. ``(("method", "exact"), ("g_floor", 0.0))``), not by the functions,
    so two controllers built alike (``ptcm() == ptcm()``) share compiled programs.
    """

    init: Callable = dataclasses.field(compare=False, repr=False)
    step: Callable = dataclasses.field(compare=False, repr=False)
    name: str = ""
    options: tuple = ()


class Adaptive(NamedTuple):
    """Adaptive parameters of Eqs. 11-12."""

    theta_f1: Array  # (3, 3) f_hat of z, x, y
    theta_f2: Array  # (3, 9) f_hat of phi, theta, psi
    theta_g1: Array  # (9,) g1_hat
    theta_g: Array  # (5,) g2..g6


def init_adaptive(design: FuzzyDesign, lanes: tuple[int, ...] = (), zero: bool = False) -> Adaptive:
    """Initial adaptive parameters; ``lanes``: the trailing lane shape (module docstring);
    ``zero``: all zeros of the same shapes (the compensation terms of the sums)."""
    f0, g0 = design.theta_f0, design.theta_g0
    if zero:
        f0, g0 = f0 * 0, g0 * 0
    return Adaptive(
        theta_f1=jnp.broadcast_to(f0[_SINGLE][:, None], (3, 3, *lanes)),
        theta_f2=jnp.broadcast_to(f0[_ATT][:, None], (3, 9, *lanes)),
        theta_g1=jnp.broadcast_to(g0[0], (9, *lanes)),
        theta_g=jnp.broadcast_to(g0[1:], (5, *lanes)),
    )


class Errors(NamedTuple):
    e: Array  # (6,)
    e_dot: Array  # (6,)
    xdd_d: Array  # (6,) desired accelerations; phi/theta entries filled after Eq. 10
    x_d: Array  # (6,) desired positions (phi/theta from the command filter)


def errors(ref: Reference, cf: Array, X: Array, t: Array, offset: Array | None = None):
    """Tracking errors against the reference; ``cf`` (2, 2) is the command filter state.

    ``ref``: a reference of any kind (:mod:`jaxquad.plant.references`). ``offset`` (12,), if
    given, is ``X - X_ref(t)`` (phi, theta entries of X_ref are zero), carried by the rollout
    so that position errors of a float32 run are not the difference of two rounded positions
    of metres (:mod:`jaxquad.sim`, "Shifted frame"); without it the errors are ``X_ref(t) - X``.
    """
    pos, vel, acc = reference(ref, t)
    lanes = X.shape[1:]  # a reference shared by the lanes has a trailing axis of 1
    if pos.shape[1:] != lanes:
        pos, vel, acc = (jnp.broadcast_to(a, (6, *lanes)) for a in (pos, vel, acc))
    if offset is None:
        e, e_dot = pos - X[:6], vel - X[6:]
    else:
        e, e_dot = -offset[:6], -offset[6:]
    e = e.at[1:3].set(cf[:, 0] - X[1:3])
    e_dot = e_dot.at[1:3].set(cf[:, 1] - X[7:9])
    return Errors(e, e_dot, acc, pos.at[1:3].set(cf[:, 0]))


def surfaces(ref, state, X, t, gains, offset=None):
    """Errors, sliding surfaces (Eq. 14) and the t^r latch (Eq. 19) of one step.

    ``state``: a controller state with the command filter ``cf`` and the latch fields
    ``s_prev``, ``tr``, ``latched``, ``armed``; ``gains`` with ``lam`` and ``vartheta``.
    Returns ``(errors, s, tr, latched, armed)`` (:func:`~jaxquad.control.sliding.latch_tr`).
    """
    err = errors(ref, state.cf, X, t, offset)
    s = sliding_surface(err.e, err.e_dot, gains.lam)
    st = state
    tr, latched, armed = latch_tr(t, s, st.s_prev, st.tr, st.latched, st.armed, gains.vartheta)
    return err, s, tr, latched, armed


def _grades(x: Array, sets: IT2Gaussian, rng: Array, type2: bool):
    x = jnp.clip(x, -rng, rng)[:, None]
    if type2:
        return it2_gaussian(x, sets)
    mid = gaussian(x, 0.5 * (sets.mean_lo + sets.mean_hi), 0.5 * (sets.sigma_lo + sets.sigma_hi))
    return mid, mid


def _pairs(g: Array) -> Array:
    """Product grades of the two-input rule bases: (6, 3, *lanes) -> (3, 9, *lanes)."""
    return (g[_PAIR_A][:, :, None] * g[_PAIR_B][:, None, :]).reshape((3, 9, *g.shape[2:]))


def fuzzy_basis(
    theta: Array, w_lo: Array, w_up: Array, *, type2: bool, method: str, axis: int
) -> Array:
    """xi = (xi_l + xi_r) / 2 of Eq. 11 with theta_l = theta_r = theta (or type-1 w / sum w);
    the rules on ``axis``."""
    if not type2:
        return t1_basis(jnp.broadcast_to(w_lo, jnp.broadcast_shapes(w_lo.shape, theta.shape)), axis)
    xi_l, xi_r = type_reduce_basis(theta, theta, w_lo, w_up, method, axis)
    return 0.5 * (xi_l + xi_r)


class Approx(NamedTuple):
    f_hat: Array  # (6,)
    g1_hat: Array
    xi_f1: Array  # (3, 3)
    xi_f2: Array  # (3, 9)
    xi_g1: Array  # (9,)


def approximate(
    design: FuzzyDesign, adaptive: Adaptive, e_dot: Array, X: Array, *, type2: bool, method: str
) -> Approx:
    """f1..f6 hat and g1 hat (Eq. 11) from the error rates and the attitude."""
    lo, up = _grades(e_dot, design.edot, design.edot_range, type2)
    kw = dict(type2=type2, method=method)
    xi_f1 = fuzzy_basis(adaptive.theta_f1, lo[_SINGLE], up[_SINGLE], axis=1, **kw)
    xi_f2 = fuzzy_basis(adaptive.theta_f2, _pairs(lo), _pairs(up), axis=1, **kw)
    alo, aup = _grades(X[1:3], design.att, design.att_range, type2)
    grid = lambda a: (a[0][:, None] * a[1][None, :]).reshape((9, *a.shape[2:]))  # noqa: E731
    xi_g1 = fuzzy_basis(adaptive.theta_g1, grid(alo), grid(aup), axis=0, **kw)
    f1 = axis_sum(xi_f1 * adaptive.theta_f1, 1)
    f2 = axis_sum(xi_f2 * adaptive.theta_f2, 1)
    f_hat = jnp.stack([f1[0], f2[0], f2[1], f2[2], f1[1], f1[2]])
    return Approx(f_hat, axis_sum(xi_g1 * adaptive.theta_g1, 0), xi_f1, xi_f2, xi_g1)


class Allocation(NamedTuple):
    u: Array  # (6,) u1..u4 and the virtual u5, u6
    phi_d: Array  # raw Eq. 10 outputs
    theta_d: Array
    saturated: Array
    cf_next: Array  # (2, 2) command filter state at t + dt


def allocate(
    design: FuzzyDesign,
    adaptive: Adaptive,
    approx: Approx,
    num: Array,
    X: Array,
    cf: Array,
    dt: Array,
    g_floor: float,
) -> Allocation:
    """Steps 4 of the module docstring. ``num`` (6,) excludes the phi/theta feedforward."""
    u1 = safe_divide(num[0], approx.g1_hat, g_floor)
    g56 = adaptive.theta_g[3:] * u1
    u56 = safe_divide(num[4:], g56, g_floor)
    phi_d, theta_d, sat = desired_attitude(u56[0], u56[1], X[3])
    # stored once: the arcsines are otherwise recomputed by each consumer (XLA:CPU copies
    # cheap producers into every fusion that reads them, :mod:`jaxquad.numerics.fusion`)
    phi_d, theta_d = materialize(phi_d), materialize(theta_d)
    cmd = jnp.stack([phi_d, theta_d])
    acc = filter_accel(cf, cmd, design.filter_omega, design.filter_zeta)
    # u2, u3 (with the filter's acceleration) apart from u4: an ``.at[].add`` of the rows
    # becomes a dynamic-update-slice inside the division's fusion, which XLA:CPU leaves scalar
    u23 = safe_divide(num[1:3] + acc, adaptive.theta_g[:2], g_floor)
    u4 = safe_divide(num[3], adaptive.theta_g[2], g_floor)
    u = jnp.concatenate([u1[None], u23, u4[None], u56])
    cf_next = filter_advance(cf, acc, dt)
    return Allocation(u, phi_d, theta_d, sat, cf_next)


def adapt_rates(gamma_f: Array, gamma_g: Array, s: Array, approx: Approx, u: Array) -> Adaptive:
    """Eq. 20: theta_f' = -gamma_f s xi_f; theta_g' = -gamma_g s u (xi | u1), as an Adaptive."""
    sf1 = (gamma_f * s)[_SINGLE][:, None]
    sf2 = (gamma_f * s)[_ATT][:, None]
    ones = jnp.ones((3, *u.shape[1:]), u.dtype)
    dg = -gamma_g[1:] * s[1:] * u[1:] * jnp.concatenate([ones, u[:1], u[:1]])
    return Adaptive(
        theta_f1=-sf1 * approx.xi_f1,
        theta_f2=-sf2 * approx.xi_f2,
        theta_g1=-gamma_g[0] * s[0] * u[0] * approx.xi_g1,
        theta_g=dg,
    )


def euler(theta, theta_lo, rate, dt):
    """One explicit Euler step ``theta + dt * rate`` of a pytree of adaptive parameters,
    accumulated compensated (:mod:`jaxquad.numerics.compensated`): returns ``(theta, theta_lo)``."""
    return compensated.tree_add(theta, theta_lo, jax.tree.map(lambda r: dt * r, rate))


def step_aux(s: Array, err: Errors, alloc: Allocation) -> dict:
    """Per-step outputs the rollout records (both controllers)."""
    return dict(
        s=s, e=err.e, phi_d=alloc.phi_d, theta_d=alloc.theta_d, sat=alloc.saturated, u56=alloc.u[4:]
    )
