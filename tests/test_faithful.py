"""Issue 8's faithful closed loop: live roll/pitch reaching terms (t^r latch arming), float32
that tracks float64 (shifted frame + compensated sums), gradients that are never NaN.

The 80-s paper-scenario runs (PTCM, float32 and float64) are computed once per module and
keep their final controller state, so the t^r and theta_alpha checks read the real run.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import f64

from jaxquad import batch
from jaxquad.control.params import default_design, ptcm_gains
from jaxquad.control.ptcm import PTCMParams, ptcm
from jaxquad.numerics import compensated
from jaxquad.plant.integrate import plant_step, plant_step_offset
from jaxquad.plant.reference import reference_increment, reference_state
from jaxquad.plant.scenario import paper_scenario
from jaxquad.sim.closed_loop import SimConfig, _parts, rollout
from jaxquad.sim.metrics import metrics_finalize, metrics_init, safe_sqrt

F32, F64 = jnp.float32, jnp.float64
LONG = SimConfig(duration=80.0, windows=((0.0, 80.0), (10.0, 80.0)))


@functools.cache
def paper_run(dtype):
    """80-s PTCM run of the paper scenario: (metrics, initial and final controller state)."""
    params = PTCMParams(ptcm_gains(dtype), default_design(dtype))
    sc = paper_scenario(dtype)

    def run(params, sc):
        init, step, finish = _parts(ptcm(), params, sc, LONG)
        c0 = init()
        c, _ = jax.lax.scan(lambda c, k: (step(c, k)[0], None), c0, jnp.arange(LONG.n_steps))
        return finish(c), c0.ctrl, c.ctrl

    return jax.tree.map(np.asarray, jax.jit(run)(params, sc))


# --------------------------------------------------------------------------------------------
# 1. every axis's reaching terms are live
# --------------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("dtype", [F32, F64], ids=["f32", "f64"])
def test_paper_scenario_every_axis_latches_late_and_theta_alpha_moves(dtype):
    m, st0, st = paper_run(dtype)
    assert not m["diverged"]
    # roll and pitch start on their surfaces (the command filter starts at the attitude):
    # before the arming rule their t^r stayed 0 and theta_alpha(2), theta_alpha(3) never moved
    assert np.all(st.latched) and np.all(st.armed)
    assert np.all(f64(st.tr) > 0.01), st.tr
    d_alpha = np.abs(f64(st.theta_sm[1]) - f64(st0.theta_sm[1])).max(axis=-1)  # per axis
    assert np.all(d_alpha > 0.1), d_alpha


# --------------------------------------------------------------------------------------------
# 2. float32 tracks float64 on the paper scenario (the targets: 25 %, 2 %, 10 %)
# --------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_float32_matches_float64_on_the_paper_scenario():
    m32, s0_32, s32 = paper_run(F32)
    m64, s0_64, s64 = paper_run(F64)
    w = 1  # 10-80 s
    # chattering of u2, u3: was 20x / 13x float64 (0.37 / 0.41 vs 0.018 / 0.031); now ~3e-4
    np.testing.assert_allclose(f64(m32["chattering"][w]), m64["chattering"][w], rtol=3e-3)
    # tracking RMS, every axis: agreed to ~1e-6 before, ~1e-6 now
    np.testing.assert_allclose(f64(m32["rmse"][w]), m64["rmse"][w], rtol=2e-4)
    # change of theta_g(2..6) over 80 s (value = hi + lo): float32 lost 19-100 % of it before
    d32 = f64(s32.adaptive.theta_g) + f64(s32.adaptive_lo.theta_g) - f64(s0_32.adaptive.theta_g)
    d64 = f64(s64.adaptive.theta_g) + f64(s64.adaptive_lo.theta_g) - f64(s0_64.adaptive.theta_g)
    np.testing.assert_allclose(d32, d64, rtol=2e-3)


def test_compensated_sum_keeps_increments_below_half_an_ulp():
    """1e5 increments of 1e-7 onto 50 in float32 (ulp 3.8e-6): a plain sum never moves."""
    inc = jnp.full(100_000, 1e-7, F32)

    @jax.jit
    def both(inc):
        def body(c, x):
            plain, hi, lo = c
            hi, lo = compensated.add(hi, lo, x)
            return (plain + x, hi, lo), None

        z = jnp.asarray(50.0, F32)
        return jax.lax.scan(body, (z, z, jnp.zeros((), F32)), inc)[0]

    plain, hi, lo = both(inc)
    exact = 50.0 + float(np.sum(np.asarray(inc, np.float64)))
    assert float(plain) == 50.0
    # exact to ~1e-7 of the accumulated change (y = inc + lo rounds at ~eps |lo| per step)
    assert abs(f64(hi) + f64(lo) - exact) < 3e-7 * (exact - 50.0)


def test_reference_increment_is_accurate_in_float32():
    ref64 = paper_scenario(F64).reference
    ref32 = paper_scenario(F32).reference
    dt = 1e-3
    for t in (0.0, 13.3, 47.9, 79.999):
        exact = reference_state(ref64, t + dt) - reference_state(ref64, t)
        np.testing.assert_allclose(
            reference_increment(ref64, jnp.asarray(t, F64), dt), exact, atol=1e-15
        )
        got = f64(reference_increment(ref32, jnp.asarray(t, F32), jnp.asarray(dt, F32)))
        naive = f64(
            reference_state(ref32, jnp.asarray(t + dt, F32))
            - reference_state(ref32, jnp.asarray(t, F32))
        )
        # float32 rounding of t itself (ulp 7.6e-6 s at 64 s) moves the phase, so compare
        # with the float64 increment at the float32 time
        t32 = float(jnp.asarray(t, F32))
        exact32 = reference_state(ref64, t32 + f64(jnp.asarray(dt, F32))) - reference_state(
            ref64, t32
        )
        assert np.max(np.abs(got - exact32)) < 2e-10
        assert np.max(np.abs(naive - exact32)) > 1e-8  # what the shifted frame avoids


def test_plant_step_offset_is_the_same_rk4_step():
    sc = paper_scenario(F64)
    rng = np.random.default_rng(3)
    for t in (0.0, 7.1, 55.0):
        X = f64(reference_state(sc.reference, t)) + rng.normal(0, 0.05, 12)
        u = jnp.asarray([30.0, 0.01, -0.02, 0.005])
        t_, dt = jnp.asarray(t), jnp.asarray(1e-3)
        direct = plant_step(sc, t_, jnp.asarray(X), u, dt)
        off = plant_step_offset(sc, t_, jnp.asarray(X) - reference_state(sc.reference, t_), u, dt)
        np.testing.assert_allclose(off + reference_state(sc.reference, t_ + dt), direct, atol=1e-13)


# --------------------------------------------------------------------------------------------
# 3. gradients that are never NaN
# --------------------------------------------------------------------------------------------
SHORT = SimConfig(duration=0.3, windows=((0.0, 0.3), (0.1, 0.3)), remat=True)


def _lanes(params, sc, lam):
    """Lanes-layout params and scenario for per-lane slopes ``lam`` (L, 6)."""
    n = lam.shape[0]
    gains = batch.to_lanes(jax.tree.map(lambda a: jnp.stack([a] * n), params.gains))
    scs, design = batch.to_lanes(jax.tree.map(lambda a: jnp.stack([a] * n), sc), params.design)
    return params._replace(gains=gains._replace(lam=lam.T), design=design), scs


def _loss(lam, omega):
    """Sum over lanes of the position mean square plus the divergence surrogate; ``omega``
    (the command filter's bandwidth) is shared by all lanes."""
    p0 = PTCMParams(ptcm_gains(F64), default_design(F64))
    p0 = p0._replace(design=p0.design._replace(filter_omega=omega))
    p, scs = _lanes(p0, paper_scenario(F64), lam)
    m, _ = rollout(ptcm(), p, scs, SHORT)
    pos = m["ms"][0][jnp.array([0, 4, 5])]
    return jnp.sum(pos) + jnp.sum(m["divergence_penalty"][0]), m


def test_gradient_with_a_diverging_lane_is_finite_and_leaves_other_lanes_alone():
    lam0 = ptcm_gains(F64).lam
    lam3 = jnp.stack([lam0, lam0 * 0 + 1e3, 1.2 * lam0])  # lane 1 diverges within 10 ms
    omega = jnp.asarray(40.0, F64)
    grad = jax.jit(jax.grad(lambda lam, om: _loss(lam, om)[0], argnums=(0, 1)))
    _, m = jax.jit(_loss)(lam3, omega)
    assert np.asarray(m["diverged"]).tolist() == [False, True, False]
    g_lam, g_om = grad(lam3, omega)
    assert np.all(np.isfinite(g_lam)) and np.isfinite(g_om)
    # the same program with lane 1 healthy: lanes 0 and 2 get the same gradient
    g2_lam, _ = grad(lam3.at[1].set(lam0), omega)
    keep = jnp.array([0, 2])
    np.testing.assert_allclose(g_lam[keep], g2_lam[keep], rtol=1e-12, atol=1e-300)
    # the diverged lane's surrogate is near its maximum: 1 per step after divergence
    t_div = float(m["t_diverged"][1])
    assert float(m["divergence_penalty"][0][1]) >= (0.3 - t_div) / 0.3 - 1e-9


@pytest.mark.slow
def test_divergence_penalty_is_tiny_when_healthy():
    m, _, _ = paper_run(F64)
    # 10-80 s: |phi|, |theta| ~ 0.05 rad -> q ~ 1e-3, q^2 ~ 1e-6 (positions ~1e-7)
    assert 0 < float(m["divergence_penalty"][1]) < 1e-5


def test_rmse_of_an_empty_window_has_a_zero_gradient():
    acc = metrics_init(1, F64)
    windows = jnp.asarray([[0.0, 1.0]])

    def rmse(sq):
        m = metrics_finalize(acc._replace(sq=sq), windows, jnp.asarray(1e-3), False, jnp.inf)
        return m.rmse.sum()

    g = jax.grad(rmse)(jnp.zeros((1, 6)))
    assert np.all(g == 0)
    assert float(jax.grad(safe_sqrt)(0.0)) == 0.0
    np.testing.assert_allclose(jax.grad(safe_sqrt)(4.0), 0.25)
