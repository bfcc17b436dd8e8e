"""The closed loop is differentiable: reverse mode through the (checkpointed) rollout agrees
with central finite differences, and no gradient is NaN."""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxquad import PTCMParams, SimConfig, default_design, paper_scenario, ptcm, ptcm_gains, rollout

F64 = jnp.float64


@functools.cache
def _loss_fn(remat, block=0):
    """``(loss, gains0, grad)``: one compiled ``grad`` (w.r.t. lam and gamma_mu) per remat
    setting (``block``: checkpoints of that many steps too), shared by the tests here."""
    sc = paper_scenario(F64)
    p = PTCMParams(ptcm_gains(F64), default_design(F64))
    cfg = SimConfig(duration=0.3, windows=((0.0, 0.3),), decimate=0, remat=remat, remat_block=block)

    def loss(lam, gamma_mu):
        gains = p.gains._replace(lam=lam, gamma_mu=gamma_mu)
        m, _ = rollout(ptcm(), p._replace(gains=gains), sc, cfg)
        return jnp.sum(jnp.square(m["rmse"][0][jnp.array([0, 4, 5])]))

    return loss, p.gains, jax.jit(jax.grad(loss, argnums=(0, 1)))


def test_rollout_gradient_matches_central_differences():
    loss, g0, grad = _loss_fn(remat=True)
    grads = grad(g0.lam, g0.gamma_mu)
    for leaf in grads:
        assert np.all(np.isfinite(leaf))
    f = jax.jit(loss)
    for arg, i in ((0, 4), (0, 0), (1, 5)):
        x = [g0.lam, g0.gamma_mu]
        h = 1e-5 * max(1.0, float(x[arg][i]))
        plus, minus = list(x), list(x)
        plus[arg] = x[arg].at[i].add(h)
        minus[arg] = x[arg].at[i].add(-h)
        fd = (f(*plus) - f(*minus)) / (2 * h)
        np.testing.assert_allclose(grads[arg][i], fd, rtol=1e-4, atol=1e-10)


def test_remat_does_not_change_the_gradient():
    _, g0, grad_r = _loss_fn(remat=True)
    _, _, grad_p = _loss_fn(remat=False)
    for gr, gp in zip(grad_r(g0.lam, g0.gamma_mu), grad_p(g0.lam, g0.gamma_mu), strict=True):
        np.testing.assert_allclose(gr, gp, rtol=1e-9, atol=1e-14)


def test_block_checkpoints_do_not_change_the_gradient():
    """Checkpoints of blocks of 17 of the 300 steps (17 blocks and a remainder of 11 steps)
    around the per-step ones (the tuner's gradient past ``PER_STEP_LANE_STEPS``), against
    the rollout kept whole."""
    _, g0, grad_p = _loss_fn(remat=False)
    _, _, grad_b = _loss_fn(remat=True, block=17)
    for gb, gp in zip(grad_b(g0.lam, g0.gamma_mu), grad_p(g0.lam, g0.gamma_mu), strict=True):
        np.testing.assert_allclose(gb, gp, rtol=1e-9, atol=1e-14)


def test_lanes_gradient_matches_per_lane_gradients():
    """Reverse mode through the lanes layout (what a batched tuner differentiates): the
    gradient of a sum over 3 lanes with respect to each lane's slopes is that lane's own
    unbatched gradient."""
    from jaxquad import batch

    _, g0, grad = _loss_fn(remat=True)
    sc = paper_scenario(F64)
    p = PTCMParams(ptcm_gains(F64), default_design(F64))
    cfg = SimConfig(duration=0.3, windows=((0.0, 0.3),), decimate=0, remat=True)
    lam = jnp.stack([g0.lam, 1.2 * g0.lam, 0.8 * g0.lam])  # (3, 6): one slope set per lane

    def lanes_loss(lam_l):
        gains = batch.to_lanes(jax.tree.map(lambda a: jnp.stack([a] * 3), p.gains))
        scs, design = batch.to_lanes(jax.tree.map(lambda a: jnp.stack([a] * 3), sc), p.design)
        gains = gains._replace(lam=lam_l.T)
        m, _ = rollout(ptcm(), p._replace(gains=gains, design=design), scs, cfg)
        return jnp.sum(jnp.square(m["rmse"][0][jnp.array([0, 4, 5])]))

    g_lanes = jax.jit(jax.grad(lanes_loss))(lam)
    for i in range(3):
        g_one = grad(lam[i], g0.gamma_mu)[0]
        np.testing.assert_allclose(g_lanes[i], g_one, rtol=1e-9, atol=1e-14)
