"""PTCM: the proposed IT2 adaptive fuzzy reaching sliding-mode controller (Eqs. 11-32).

``u_i = g_i_hat^-1 (X_d_i'' - f_i_hat + lambda_i e_i' - u_sm_hat_i)`` (Eq. 31) with
``u_sm_hat = u_eta_hat + u_alpha_hat + u_mu_hat`` from three IT2 adaptive fuzzy systems on
``s_i`` (Eq. 29) that share one firing interval per axis::

    u_eta_hat   = xi_eta . theta_eta |h(s)|      theta_eta'   = -gamma_eta s |h(s)| xi_eta
    u_alpha_hat = xi_alpha . theta_alpha t^r     theta_alpha' = -gamma_alpha s t^r xi_alpha
    u_mu_hat    = xi_mu . theta_mu |s|           theta_mu'    = -gamma_mu s^2 sign(s) xi_mu

(Eq. 32); f_hat, g_hat adapt by Eq. 20. Adaptive states advance by explicit Euler.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from jaxquad.control import core
from jaxquad.control.command_filter import filter_init
from jaxquad.control.core import Controller
from jaxquad.control.params import FuzzyDesign, PTCMGains
from jaxquad.control.sliding import h_reach
from jaxquad.fuzzy import METHODS, it2_gaussian
from jaxquad.numerics.fusion import materialize
from jaxquad.numerics.unrolled import axis_sum

__all__ = ["Controller", "PTCMState", "PTCMParams", "ptcm"]


class PTCMParams(NamedTuple):
    gains: PTCMGains
    design: FuzzyDesign


class PTCMState(NamedTuple):
    adaptive: core.Adaptive
    theta_sm: Array  # (3, 6, 3): eta, alpha, mu consequents per axis
    tr: Array  # (6,) t^r
    latched: Array  # (6,) bool: t^r frozen
    armed: Array  # (6,) bool: |s| has exceeded vartheta (Eq. 19 latch)
    s_prev: Array  # (6,)
    cf: Array  # (2, 2) command filter
    adaptive_lo: core.Adaptive  # compensation terms of the sums (jaxquad.numerics.compensated)
    theta_sm_lo: Array


def ptcm(method: str = "exact", g_floor: float = 0.0) -> Controller:
    """Build the PTCM ``init``/``step`` pair. ``method``: type reduction (static);
    ``g_floor``: optional guard on |g_hat| in the divisions (0 = the printed law)."""
    if method not in METHODS:
        raise ValueError(f"ptcm: method must be one of {METHODS}, got {method!r}")
    if not g_floor >= 0:
        raise ValueError(f"ptcm: g_floor must be >= 0, got {g_floor!r}")
    g_floor = float(g_floor)

    def init(params: PTCMParams, x0: Array) -> PTCMState:
        design, lanes = params.design, x0.shape[1:]
        z6 = jnp.zeros((6, *lanes), x0.dtype)
        return PTCMState(
            adaptive=core.init_adaptive(design, lanes),
            theta_sm=jnp.broadcast_to(design.theta_sm0[:, None, None], (3, 6, 3, *lanes)),
            tr=z6,
            latched=jnp.zeros((6, *lanes), bool),
            armed=jnp.zeros((6, *lanes), bool),
            s_prev=z6,
            cf=filter_init(x0),
            adaptive_lo=core.init_adaptive(design, lanes, zero=True),
            theta_sm_lo=jnp.zeros((3, 6, 3, *lanes), x0.dtype),
        )

    def step(params: PTCMParams, st: PTCMState, X: Array, t: Array, ref, dt: Array, offset=None):
        gains, design = params.gains, params.design
        err, s, tr, latched, armed = core.surfaces(ref, st, X, t, gains, offset)
        adaptive = st.adaptive
        approx = core.approximate(design, adaptive, err.e_dot, X, type2=True, method=method)
        # IT2-AFRSMS (Eq. 29): one firing interval per axis, three consequent vectors
        lo, up = it2_gaussian(jnp.clip(s, -design.s_range, design.s_range)[:, None], design.s)
        xi = core.fuzzy_basis(st.theta_sm, lo, up, type2=True, method=method, axis=2)  # (3, 6, 3)
        k = axis_sum(xi * st.theta_sm, 2)  # (3, 6)
        h_abs, s_abs = jnp.abs(h_reach(s, gains.N)), jnp.abs(s)
        regress = jnp.stack([h_abs, tr, s_abs])  # (3, 6): |h(s)|, t^r, |s| of Eq. 29
        # stored once: each division of core.allocate would recompute its rows' sums
        u_sm = materialize(axis_sum(k * regress, 0))
        num = err.xdd_d + gains.lam * err.e_dot - approx.f_hat - u_sm
        alloc = core.allocate(design, adaptive, approx, num, X, st.cf, dt, g_floor)
        gam = jnp.stack([gains.gamma_eta, gains.gamma_alpha, gains.gamma_mu])
        dtheta = -(gam * s * regress)[:, :, None] * xi  # Eq. 32: s^2 sign(s) = s |s|
        rates = core.adapt_rates(gains.gamma_f, gains.gamma_g, s, approx, alloc.u)
        (adaptive, theta_sm), (adaptive_lo_next, sm_lo) = core.euler(
            (adaptive, st.theta_sm), (st.adaptive_lo, st.theta_sm_lo), (rates, dtheta), dt
        )
        new = PTCMState(
            adaptive, theta_sm, tr, latched, armed, s, alloc.cf_next, adaptive_lo_next, sm_lo
        )
        return alloc.u[:4], new, core.step_aux(s, err, alloc)

    return Controller(init, step, "ptcm", (("method", method), ("g_floor", g_floor)))
