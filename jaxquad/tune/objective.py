"""The tuning problem as an engineer states it: minimise a risk measure of the per-seed
position error over the disturbance family, subject to no more chattering than the base
(Table 2) gains and no divergence.

For a gain set evaluated on draws s = 1..S (each a seed and an amplitude scale), with the
base gains on the same draws::

    e_s   = ms_z + ms_x + ms_y                 position mean square over the window (m^2)
    f     = log risk_s(e_s)                    risk: mean, CVaR_alpha (mean of the worst
                                               1 - alpha) or the alpha-quantile
    g_j   = log(mean_{s nominal} c_sj / mean_{s nominal} c0_sj) - log(1 + tolerance)
                                               the chattering index c (TV / s) of input j
                                               against the base's c0, seed mean, j in
                                               objective.constrained            (<= 0)
    w_j   = log(max_{s stressed} c_sj / c0_sj) - log(max_seed_ratio)   per stressed seed (<= 0)
    d     = number of diverged draws                                                 (= 0)
    s_j   = log(mean c_sj / mean c0_sj over the start-up window) - log(startup_ratio)
                                               optional (objective.startup_ratio): nominal
                                               draws, 0.5 s to the window's start   (<= 0)

``violation = sum_j max(g_j, 0) + sum_j max(w_j, 0) + d (+ sum_j max(s_j, 0))``; a set is
feasible when it is 0.
Ranking is feasibility first (Deb's rule: every feasible set before every infeasible one,
feasible sets by ``f``, infeasible ones by ``violation``), so no penalty weight has to be
tuned per problem. The gradient strategy differentiates an augmented Lagrangian of the same
``f`` and ``g`` (:func:`lagrangian`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

__all__ = [
    "Assessment", "assess", "draw_failures", "rank_key", "lagrangian", "risk", "ratio_bound",
    "POS",
]  # fmt: skip

POS = np.array([0, 4, 5])  # z, x, y in the metrics' axis order (z, phi, theta, psi, x, y)
_TINY = 1e-30


class Assessment(NamedTuple):
    """Per gain set (leading axis P), float64 NumPy."""

    f: np.ndarray  # (P,) log risk of the position mean square
    ratio: np.ndarray  # (P, 4) seed-mean chattering index / the base's (nominal draws)
    worst: np.ndarray  # (P, 4) max over stressed draws of the per-seed ratio (0: none)
    diverged: np.ndarray  # (P,) diverged draws
    violation: np.ndarray  # (P,) 0 = feasible
    rms: np.ndarray  # (P,) root of the seed-mean position mean square, nominal draws (m)
    startup: np.ndarray | None = None  # (P, 4) seed-mean start-up ratio (startup_ratio)

    @property
    def feasible(self) -> np.ndarray:
        return self.violation == 0


def risk(e, kind: str, alpha: float, axis: int = -1):
    """The risk measure of per-seed errors ``e`` along ``axis`` (NumPy or jnp, sortable and
    differentiable almost everywhere): ``mean``, ``cvar`` (mean of the largest
    ``ceil((1 - alpha) S)``) or ``quantile`` (linear interpolation, numpy's default)."""
    xp = jnp if isinstance(e, jnp.ndarray) else np
    if kind == "mean":
        return xp.mean(e, axis)
    if kind == "quantile":
        return xp.quantile(e, alpha, axis=axis)
    n = e.shape[axis]
    k = max(1, int(np.ceil((1 - alpha) * n - 1e-9)))
    top = -xp.sort(-e, axis=axis)
    return xp.mean(xp.take(top, xp.arange(k), axis=axis), axis)


def assess(metrics, base, nominal, stressed, obj, window: int = 0) -> Assessment:
    """Assess gain sets from their metrics (leaves (P, S, ...)) and the base gains' on the
    same draws (leaves (S, ...)). ``nominal``, ``stressed`` (S,) bool masks of the draws
    that enter the seed-mean constraint and the per-seed one; ``obj`` the
    ``[objective]`` section. With no nominal draw there is no seed-mean constraint
    (``ratio`` and ``rms`` nan)."""
    ms = np.asarray(metrics["ms"], np.float64)[:, :, window][..., POS].sum(-1)  # (P, S)
    ch = np.asarray(metrics["chattering"], np.float64)[:, :, window]  # (P, S, 4)
    dv = np.asarray(metrics["diverged"], bool)
    ch0 = np.asarray(base["chattering"], np.float64)[:, window]  # (S, 4)
    dv0 = np.asarray(base["diverged"], bool)
    cons = np.zeros(4, bool)
    cons[[int(u[1]) - 1 for u in obj.constrained]] = True
    f = np.log(np.maximum(risk(ms, obj.risk, obj.alpha), _TINY))
    has_nominal = bool(nominal.any())
    with np.errstate(divide="ignore", invalid="ignore"):
        if has_nominal:
            ratio = ch[:, nominal].mean(1) / ch0[nominal].mean(0)
        else:  # no nominal draw: ratio and rms nan
            ratio = np.full(ch.shape[::2], np.nan)
        per_seed = np.where(ch0 > 0, ch / ch0, np.where(ch > 0, np.inf, 1.0))
    both = (~dv & ~dv0)[..., None] & stressed[None, :, None]
    worst = np.where(both, per_seed, 0.0).max(1) if ch.shape[1] else np.zeros(ch.shape[::2])
    with np.errstate(divide="ignore"):
        g = np.log(np.where(np.isfinite(ratio), ratio, np.inf)) - np.log1p(obj.tolerance)
        w = np.log(np.maximum(worst, _TINY)) - np.log(obj.max_seed_ratio)
    g, w = np.where(cons & has_nominal, g, -np.inf), np.where(cons, w, -np.inf)
    violation = np.maximum(g, 0).sum(1) + np.maximum(w, 0).sum(1) + dv.sum(1)
    startup = None
    if obj.startup_ratio is not None and has_nominal:  # window 1: the start-up (problem.py)
        c1 = np.asarray(metrics["chattering"], np.float64)[:, nominal, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            startup = c1.mean(1) / np.asarray(base["chattering"], np.float64)[nominal, 1].mean(0)
            gs = np.log(np.where(np.isfinite(startup), startup, np.inf))
        gs = np.where(cons, gs - np.log(obj.startup_ratio), -np.inf)
        violation = violation + np.maximum(gs, 0).sum(1)
    violation = np.where(np.isfinite(violation), violation, 1e30)
    rms = np.sqrt(ms[:, nominal].mean(1)) if has_nominal else np.full(len(ms), np.nan)
    return Assessment(f, ratio, worst, dv.sum(1), violation, rms, startup)


def ratio_bound(metrics, base, nominal, z: float, window: int = 0) -> np.ndarray:
    """(P, 4) one-sided upper confidence bound ``r + z se`` of the seed-mean chattering
    ratio ``r = mean_s c_s / mean_s c0_s`` over the ``nominal`` draws (paired: the base on
    the same draws), ``se`` by the delta method: the standard error of the mean of
    ``d_s = c_s - r c0_s`` over ``mean_s c0_s``. ``z = 0``: ``r`` itself; nan with fewer
    than two nominal draws."""
    ch = np.asarray(metrics["chattering"], np.float64)[:, nominal, window]  # (P, n, 4)
    ch0 = np.asarray(base["chattering"], np.float64)[nominal, window]  # (n, 4)
    n = ch.shape[1]
    if n < 2:
        return np.full((ch.shape[0], 4), np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = ch.mean(1) / ch0.mean(0)
        d = ch - r[:, None] * ch0[None]
        se = d.std(1, ddof=1) / np.sqrt(n) / ch0.mean(0)
    return r + z * se


def draw_failures(metrics, base, obj, window: int = 0) -> np.ndarray:
    """(S,) how many of the gain sets fail each draw: diverge, or (where neither they nor
    the base diverge) chatter more than ``max_seed_ratio`` x the base on a constrained
    input -- the per-draw terms of ``d`` and ``w_j`` above."""
    ch = np.asarray(metrics["chattering"], np.float64)[:, :, window]  # (P, S, 4)
    ch0 = np.asarray(base["chattering"], np.float64)[:, window]  # (S, 4)
    dv = np.asarray(metrics["diverged"], bool)
    cons = [int(u[1]) - 1 for u in obj.constrained]
    with np.errstate(divide="ignore", invalid="ignore"):
        over = (ch > obj.max_seed_ratio * ch0)[..., cons].any(-1)
    over &= ~dv & ~np.asarray(base["diverged"], bool)[None]
    return (dv | over).sum(0)


def rank_key(a: Assessment) -> np.ndarray:
    """Scalar fitness (lower is better) that orders sets feasibility first: ``f`` for
    feasible sets, ``1e6 + violation`` otherwise (``f`` is a log, far below 1e6)."""
    return np.where(a.feasible, a.f, 1e6 + a.violation)


def lagrangian(metrics, base, nominal, obj, lam, mu, window: int = 0):
    """Augmented Lagrangian (jnp, differentiable) of one gain set's metrics (leaves (S,
    ...)) against the base's on the same draws (no gradient flows through them):
    ``f + sum_j psi(g_j, lam_j, mu) + mean_s divergence_penalty`` with the inequality
    term ``psi(g, l, mu) = l g + mu g^2 / 2`` for ``g >= -l / mu``, else ``-l^2 / (2 mu)``
    (Bertsekas 1982, Sec. 3.1). Returns ``(loss, g (4,))``; the multipliers of the
    constrained inputs are updated by the caller, ``lam <- max(0, lam + mu g)``."""
    ms = metrics["ms"][:, window][:, POS].sum(-1)
    f = jnp.log(jnp.maximum(risk(ms, obj.risk, obj.alpha, axis=0), _TINY))
    ch = metrics["chattering"][:, window]
    ch0 = base["chattering"][:, window]
    nom = jnp.asarray(nominal, ch.dtype)[:, None]
    ratio = jnp.sum(ch * nom, 0) / jnp.maximum(jnp.sum(ch0 * nom, 0), _TINY)
    g = jnp.log(jnp.maximum(ratio, _TINY)) - jnp.log1p(obj.tolerance)
    cons = jnp.asarray([f"u{j + 1}" in obj.constrained for j in range(4)], ch.dtype)
    psi = jnp.where(g >= -lam / mu, lam * g + mu * g**2 / 2, -(lam**2) / (2 * mu))
    pen = jnp.mean(metrics["divergence_penalty"][:, window])
    return f + jnp.sum(cons * psi) + pen, g * cons
