"""Closed-loop rollouts (``jaxquad.sim.rollout``): tracking, numerical health, dtype agreement,
divergence as data, and the in-scan metrics against a NumPy recomputation.

Each (controller, dtype, SimConfig) is jitted once in a module-scoped cache; scenarios and
parameter pytrees are traced arguments, so e.g. the calm and the disturbed scenario, or absurd
gains, reuse one compiled rollout.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import calm

from jaxquad.control.cmtc import CMTCParams, cmtc
from jaxquad.control.params import cmtc_gains, default_design, ptcm_gains
from jaxquad.control.ptcm import PTCMParams, ptcm
from jaxquad.plant.scenario import paper_scenario
from jaxquad.sim.closed_loop import SimConfig, rollout

POS = [0, 4, 5]  # z, x, y in the Eq. 8 order
LONG = SimConfig(duration=80.0, windows=((0.0, 80.0), (10.0, 80.0)), decimate=100)
SHORT = SimConfig(duration=10.0, windows=((0.0, 10.0), (5.0, 10.0), (8.0, 10.0)))
METRIC_KEYS = ("rmse", "max_abs", "chattering", "effort", "saturated_steps", "samples")

# Bounds of the 80-s paper scenario, window 10-80 s, axes [z, phi, theta, psi, x, y] (m, rad):
# 1.3x the values measured on commit 41c7cfe (float64 and float32 agree to 3-4 digits), with
#   m, _ = jax.jit(lambda p, s: rollout(ptcm(), p, s, LONG))(params_for("ptcm", dt),
#                                                           paper_scenario(dt))
#   m["rmse"][1], m["max_abs"][1]
# Re-measure after a controller change (e.g. the t^r latch fix) and update these lines.
# measured PTCM rmse 2.11e-4 5.10e-3 2.67e-3 3.39e-3 6.74e-3 4.89e-3
#              max  3.79e-4 1.28e-2 5.28e-3 6.94e-3 1.98e-2 1.46e-2
# measured CMTC rmse 3.31e-2 7.62e-2 1.23e-2 9.13e-3 3.79e-2 5.37e-2
#              max  7.56e-2 1.95e-1 5.37e-2 1.85e-2 1.25e-1 1.52e-1
BOUND_RMSE = {
    "ptcm": [2.8e-4, 6.7e-3, 3.5e-3, 4.5e-3, 8.8e-3, 6.4e-3],
    "cmtc": [4.3e-2, 9.9e-2, 1.6e-2, 1.2e-2, 4.9e-2, 7.0e-2],
}
BOUND_MAX = {
    "ptcm": [4.9e-4, 1.7e-2, 6.9e-3, 9.1e-3, 2.6e-2, 1.9e-2],
    "cmtc": [9.8e-2, 2.6e-1, 7.0e-2, 2.4e-2, 1.7e-1, 2.0e-1],
}
# Ablation: PTCM without u_sm_hat (gamma_eta = gamma_alpha = gamma_mu = 0, theta_sm0 = 0, so
# u_sm_hat = 0 throughout), float64, same scenario: measured 10-80 s RMS z, x, y 9.6e-2,
# 1.6e-1, 1.7e-1 (24x to 450x the full controller). Required: at least ABLATION_FACTOR x worse.
ABLATION_FACTOR = 5.0


def controller(name, form="standard"):
    return ptcm() if name == "ptcm" else cmtc(form)


def params_for(name, dtype):
    if name == "ptcm":
        return PTCMParams(ptcm_gains(dtype), default_design(dtype))
    return CMTCParams(cmtc_gains(dtype), default_design(dtype))


@pytest.fixture(scope="module")
def compiled():
    """compiled(name, cfg, form) -> a jitted ``(params, scenario) -> (metrics, traj)``."""
    cache = {}

    def get(name, cfg, form="standard"):
        key = (name, cfg, form)
        if key not in cache:
            ctrl = controller(name, form)
            cache[key] = jax.jit(lambda p, s: rollout(ctrl, p, s, cfg))
        return cache[key]

    return get


@pytest.fixture(scope="module")
def long_runs(compiled):
    """80-s paper-scenario runs, computed on first use: runs[(name, dtype)] -> NumPy results."""
    cache = {}

    def get(name, dtype):
        if (name, dtype) not in cache:
            m, tr = compiled(name, LONG)(params_for(name, dtype), paper_scenario(dtype))
            cache[(name, dtype)] = jax.tree.map(np.asarray, (m, tr))
        return cache[(name, dtype)]

    return get


def assert_metrics_finite(m):
    for k in METRIC_KEYS:
        assert np.all(np.isfinite(m[k])), k
    assert not np.isnan(m["t_diverged"])


# --------------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("name", ["ptcm", "cmtc"])
def test_80s_paper_scenario_healthy(long_runs, name, dtype):
    m, tr = long_runs(name, dtype)
    assert_metrics_finite(m)
    assert not bool(m["diverged"])
    assert m["t_diverged"] == np.inf
    assert m["rmse"].dtype == dtype
    n = int(round(80.0 / 1e-3))
    np.testing.assert_array_equal(m["samples"], [n, int(round(70.0 / 1e-3))])
    for k in ("t", "X", "u", "e", "s", "phi_d", "theta_d"):
        assert tr[k].shape[0] == n // 100
        assert np.all(np.isfinite(tr[k])), k
    np.testing.assert_allclose(tr["t"], 0.1 * np.arange(n // 100), atol=1e-4)
    # tracking after the transient, every axis: within 1.3x of the measured values (top)
    rmse, mx = m["rmse"][1], m["max_abs"][1]
    assert np.all(rmse <= BOUND_RMSE[name]), (rmse, BOUND_RMSE[name])
    assert np.all(mx <= BOUND_MAX[name]), (mx, BOUND_MAX[name])
    # max over a later window can only be smaller or equal; rmse and max_abs are consistent
    assert np.all(m["max_abs"][1] <= m["max_abs"][0])
    assert np.all(m["rmse"] <= m["max_abs"] * (1 + 1e-6))


@pytest.mark.slow
def test_ptcm_float32_matches_float64_after_transient(long_runs):
    m32, t32 = long_runs("ptcm", jnp.float32)
    m64, t64 = long_runs("ptcm", jnp.float64)
    late = t64["t"] >= 5.0
    dpos = np.abs(t32["X"][late][:, POS].astype(np.float64) - t64["X"][late][:, POS])
    assert np.max(dpos) < 1e-3, np.max(dpos, 0)
    datt = np.abs(t32["X"][late][:, 1:4].astype(np.float64) - t64["X"][late][:, 1:4])
    assert np.max(datt) < 1e-3, np.max(datt, 0)
    np.testing.assert_allclose(m32["rmse"][1], m64["rmse"][1], rtol=0.05, atol=1e-4)


@pytest.mark.slow
def test_80s_ptcm_without_reaching_term_is_worse(compiled, long_runs):
    """Ablation: the IT2 reaching system (u_sm_hat, Eqs. 29 / 32) is what keeps the position
    errors small; with its adaptation off and zero consequents they grow measurably."""
    dtype = jnp.float64
    p = params_for("ptcm", dtype)
    zero = jnp.zeros(6, dtype)
    p = p._replace(
        gains=p.gains._replace(gamma_eta=zero, gamma_alpha=zero, gamma_mu=zero),
        design=p.design._replace(theta_sm0=jnp.zeros(3, dtype)),
    )
    m_off = jax.tree.map(np.asarray, compiled("ptcm", LONG)(p, paper_scenario(dtype))[0])
    m_on = long_runs("ptcm", dtype)[0]
    assert_metrics_finite(m_off)
    off, on = m_off["rmse"][1, POS], m_on["rmse"][1, POS]
    assert np.all(off > ABLATION_FACTOR * on), (off, on)


# --------------------------------------------------------------------------------------------
def test_ptcm_tracks_undisturbed_nominal_plant(compiled):
    """No disturbance, no parameter variation (theta_g0 is then the exact inverse input gain):
    position errors after the transient are tiny and far below the disturbed case."""
    dtype = jnp.float64
    run = compiled("ptcm", SHORT)
    sc = paper_scenario(dtype)
    p = params_for("ptcm", dtype)
    m_calm = jax.tree.map(np.asarray, run(p, calm(sc))[0])
    m_dist = jax.tree.map(np.asarray, run(p, sc)[0])
    for m in (m_calm, m_dist):
        assert not bool(m["diverged"])
        assert_metrics_finite(m)
    late_calm, late_dist = m_calm["rmse"][2, POS], m_dist["rmse"][2, POS]  # window [8, 10) s
    assert np.all(late_calm < 2e-3), late_calm
    assert late_calm[0] < 1e-6  # z: exact input gain, no drag uncertainty left to learn
    assert np.sqrt(np.mean(late_calm**2)) < 1e-3
    assert np.all(late_calm < 0.2 * late_dist), (late_calm, late_dist)
    assert np.all(m_calm["max_abs"][2, POS] < 5e-3)


def test_divergence_is_data_literal_cmtc(compiled):
    """The literal Eq. 38 form diverges: flagged with a finite time, metrics finite, and the
    metrics only count the steps before divergence."""
    dtype = jnp.float64
    cfg = SimConfig(duration=30.0, windows=((0.0, 30.0), (20.0, 30.0)), decimate=100)
    m, tr = jax.tree.map(
        np.asarray,
        compiled("cmtc", cfg, "literal")(params_for("cmtc", dtype), paper_scenario(dtype)),
    )
    assert bool(m["diverged"])
    t_div = float(m["t_diverged"])
    assert 0.0 < t_div <= 30.0
    assert_metrics_finite(m)
    # every healthy step counts; the diverging step too unless its own input left the envelope
    assert round(t_div / 1e-3) - m["samples"][0] in (0, 1)
    # the frozen state stays finite and constant after the divergence time
    assert np.all(np.isfinite(tr["X"]))
    after = tr["t"] > t_div + 1e-9
    assert after.sum() > 10
    np.testing.assert_array_equal(
        tr["X"][after], np.broadcast_to(tr["X"][after][0], (after.sum(), 12))
    )
    # ... where it diverged, not where it started (a frozen lane carries X(0) as the benign
    # input of its discarded steps; the record keeps its last healthy state)
    # (here theta' = -44.5 rad/s at the last healthy step; X(0) is at rest)
    frozen = tr["X"][after][0]
    assert np.abs(frozen[7:10] - tr["X"][0][7:10]).max() > 10.0
    # the same controller in its standard form does not diverge on this horizon
    m_std = compiled("cmtc", cfg)(params_for("cmtc", dtype), paper_scenario(dtype))[0]
    assert not bool(m_std["diverged"])


def test_divergence_is_data_absurd_gains(compiled, dtype):
    p = params_for("ptcm", dtype)
    p = p._replace(gains=p.gains._replace(gamma_eta=p.gains.gamma_eta * 1e4))
    m = jax.tree.map(np.asarray, compiled("ptcm", SHORT)(p, paper_scenario(dtype))[0])
    assert bool(m["diverged"])
    t_div = float(m["t_diverged"])
    assert 0.0 < t_div < 10.0 and math.isfinite(t_div)
    assert_metrics_finite(m)
    assert m["samples"][0] == pytest.approx(round(t_div / 1e-3), abs=1)


# --------------------------------------------------------------------------------------------
def test_metrics_match_numpy_recomputation(compiled):
    dtype = jnp.float64
    dt = 1e-3
    windows = ((0.0, 2.0), (1.0, 2.0))
    cfg = SimConfig(duration=2.0, windows=windows, decimate=1)
    m, tr = jax.tree.map(
        np.asarray, compiled("ptcm", cfg)(params_for("ptcm", dtype), paper_scenario(dtype))
    )
    assert not bool(m["diverged"])
    t, e, u = tr["t"], tr["e"], tr["u"]
    assert t.shape == (2000,) and e.shape == (2000, 6) and u.shape == (2000, 4)
    np.testing.assert_allclose(t, dt * np.arange(2000), rtol=1e-12, atol=1e-12)
    for w, (t0, t1) in enumerate(windows):
        inside = (t >= t0) & (t < t1)
        assert inside.sum() == round((t1 - t0) / dt)
        np.testing.assert_allclose(m["samples"][w], inside.sum())
        np.testing.assert_allclose(m["rmse"][w], np.sqrt(np.mean(e[inside] ** 2, 0)), rtol=1e-10)
        np.testing.assert_allclose(m["max_abs"][w], np.max(np.abs(e[inside]), 0), rtol=1e-14)
        # chattering index: total variation of u over the window / window duration
        k = np.nonzero(inside)[0]
        k = k[k >= 1]
        k = k[t[k - 1] >= t0]
        tv = np.sum(np.abs(u[k] - u[k - 1]), 0)
        np.testing.assert_allclose(m["chattering"][w], tv / (t1 - t0), rtol=1e-10)
        np.testing.assert_allclose(m["effort"][w], np.sum(u[inside] ** 2, 0) * dt, rtol=1e-10)
    # the late window is a sub-window: its max and total variation cannot exceed the full one
    assert np.all(m["max_abs"][1] <= m["max_abs"][0])
    assert np.all(m["chattering"][1] * 1.0 <= m["chattering"][0] * 2.0 + 1e-12)
    assert not bool(m["diverged"]) and m["t_diverged"] == np.inf


def test_measurement_noise_metrics_use_the_true_error():
    """With noise on, the controller sees X + noise but the metrics and the trajectory's e are
    X_d - X of the true state (checked against the reference recomputed in NumPy)."""
    from jaxquad.plant.reference import reference

    dt = jnp.float64
    sc = paper_scenario(dt)._replace(noise_std=jnp.asarray([1e-3] * 6 + [0.0] * 6, dt))
    p = PTCMParams(ptcm_gains(dt), default_design(dt))
    cfg = SimConfig(duration=0.2, windows=((0.0, 0.2),), decimate=1, noise=True)
    m, tr = jax.jit(lambda p, s: rollout(ptcm(), p, s, cfg))(p, sc)
    pos = np.asarray(jax.vmap(lambda t: reference(sc.reference, t)[0])(tr["t"]))
    e = np.asarray(tr["e"])
    X = np.asarray(tr["X"])
    for i in (0, 3, 4, 5):  # z, psi, x, y: reference known in closed form
        np.testing.assert_allclose(e[:, i], pos[:, i] - X[:, i], atol=1e-12)
    np.testing.assert_allclose(m["rmse"][0, 4], np.sqrt(np.mean(e[:, 4] ** 2)), rtol=1e-9)
    quiet = cfg._replace(noise=False)
    m0, _ = jax.jit(lambda p, s: rollout(ptcm(), p, s, quiet))(p, sc)
    assert not np.allclose(m0["rmse"], m["rmse"])  # the noise did reach the controller


def test_decimated_record_is_every_kth_step_and_metrics_do_not_depend_on_it():
    """The decimated rollout (one flat scan writing slot ceil(i / k) of a carried buffer)
    records exactly steps 0, k, 2k, ... of the every-step record, and its metrics are those
    of the metrics-only rollout, bit for bit."""
    dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    p, sc = params_for("ptcm", dtype), paper_scenario(dtype)
    out = {}
    for k in (0, 1, 7):
        cfg = SimConfig(duration=0.35, windows=((0.0, 0.35), (0.1, 0.35)), decimate=k)
        out[k] = jax.jit(lambda p, s, cfg=cfg: rollout(ptcm(), p, s, cfg))(p, sc)
    (m0, _), (m1, every), (m7, dec) = out[0], out[1], out[7]
    assert dec.t.shape == (50,)
    for name in every._fields:
        np.testing.assert_array_equal(np.asarray(getattr(every, name))[::7], getattr(dec, name))
    for m in (m1, m7):
        for name in m0._fields:
            np.testing.assert_array_equal(getattr(m, name), getattr(m0, name))
