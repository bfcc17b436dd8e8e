"""The public API: one import, controller first, jitted entry points that never recompile
for new values, and the batched evaluation equal to the host-side engine."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxquad as jq

CFG = jq.SimConfig(duration=0.05)
FAMILY = jq.DisturbanceFamily()


@pytest.fixture(scope="module")
def ptcm32():
    return jq.make("ptcm", dtype="float32")


def test_make_builds_every_registered_controller():
    for name in jq.CONTROLLERS:
        ctrl, params, sc = jq.make(name, dtype="float32")
        assert ctrl.name == name and sc.x0.dtype == jnp.float32
        assert jax.tree.leaves(params)[0].dtype == jnp.float32
    with pytest.raises(ValueError, match="ptcm"):
        jq.make("pid")


def test_make_reads_a_config(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[ptcm]\nlam = [40, 20, 20, 10, 6, 6]\n")
    _, params, _ = jq.make("ptcm", config=path, dtype="float32")
    np.testing.assert_array_equal(params.gains.lam, [40, 20, 20, 10, 6, 6])


@pytest.mark.optimized  # two programs agree to a few ulps (1e-5 apart at -O0)
def test_evaluate_equals_batch_run_and_does_not_recompile(ptcm32):
    ctrl, params, sc = ptcm32
    gains = jq.grid_gains(params.gains, {"lam_x": [4.0, 6.0]})
    seeds = jnp.arange(3)
    m = jq.evaluate(ctrl, params, sc, seeds, gains, family=FAMILY, cfg=CFG)
    assert m["rmse"].shape == (2, 3, 1, 6)
    res = jq.batch.run(
        ctrl, params, gains, range(3), family=FAMILY, cfg=CFG, lanes=2, progress=False
    )
    # the engine compiles the family's numbers in (bit-identical over chunkings), evaluate
    # traces them (a sweep never recompiles): the two programs agree to the last bits
    got, want = np.asarray(m["rmse"]).reshape(6, 1, 6), res.metrics["rmse"]
    np.testing.assert_allclose(got, want, rtol=2e-6, atol=0)
    from jaxquad.sim.batched import _evaluate

    n = _evaluate._cache_size()
    gains2 = gains._replace(lam=gains.lam * 1.1)
    jq.evaluate(ctrl, params, sc, seeds + 7, gains2, family=FAMILY, cfg=CFG)  # new values
    ctrl2, params2, sc2 = jq.make("ptcm", dtype="float32")  # equal, rebuilt objects
    jq.evaluate(ctrl2, params2, sc2, seeds, gains, family=jq.DisturbanceFamily(), cfg=CFG)
    # another disturbance amplitude (a traced range): same program
    stronger = jq.DisturbanceFamily(gust_amp=(0.5, 1.0), dm_amp=(1.0, 2.0))
    jq.evaluate(ctrl, params, sc, seeds, gains, family=stronger, cfg=CFG)
    assert _evaluate._cache_size() == n


@pytest.mark.optimized  # as users compile it
def test_evaluate_of_one_pair_is_bit_identical_to_that_pair_in_a_batch(ptcm32):
    """One (seed, gain set) pair runs as two lanes (XLA:CPU compiles one lane as scalars,
    which rounded a mean square 1.5e-6 apart), so it equals its lane in a wider batch."""
    ctrl, params, sc = ptcm32
    cfg = jq.SimConfig(duration=0.3)
    gains = jq.grid_gains(params.gains, {"lam_x": [4.0]})
    wide = jq.evaluate(ctrl, params, sc, jnp.arange(3), gains, family=FAMILY, cfg=cfg)
    one = jq.evaluate(ctrl, params, sc, jnp.arange(1, 2), gains, family=FAMILY, cfg=cfg)
    for k in ("ms", "chattering", "rmse"):
        np.testing.assert_array_equal(np.asarray(one[k])[0, 0], np.asarray(wide[k])[0, 1], k)


def test_rollout_is_jitted_and_reused(ptcm32):
    ctrl, params, sc = ptcm32
    cfg = CFG._replace(decimate=5)
    m, traj = jq.rollout(ctrl, params, sc, cfg)
    assert traj["X"].shape == (10, 12) and m["rmse"].shape == (1, 6)
    n = jq.rollout._cache_size()
    jq.rollout(jq.make("ptcm", dtype="float32")[0], params, sc._replace(x0=sc.x0 * 1.01), cfg)
    assert jq.rollout._cache_size() == n


def test_chunk_iterator_resumes_bit_for_bit(ptcm32):
    """Chunks of 2 of 5 gain sets: a run resumed at chunk 1 reproduces chunks 1 and 2, and
    every chunk equals evaluate of its own sets (padding dropped)."""
    ctrl, params, sc = ptcm32
    gains = jq.grid_gains(params.gains, {"lam_x": [3.0, 4.0, 5.0, 6.0, 7.0]})
    kw = dict(family=FAMILY, cfg=CFG, chunk=2)
    seeds = jnp.arange(2)
    full = list(jq.batch.iter_chunks(ctrl, params, sc, seeds, gains, **kw))
    assert [(k, list(s)) for k, s, _ in full] == [(0, [0, 1]), (1, [2, 3]), (2, [4])]
    resumed = list(jq.batch.iter_chunks(ctrl, params, sc, seeds, gains, start=1, **kw))
    for (_, _, a), (_, _, b) in zip(full[1:], resumed, strict=True):
        np.testing.assert_array_equal(a.rmse, b.rmse)
    assert full[2][2].rmse.shape == (1, 2, 1, 6)
