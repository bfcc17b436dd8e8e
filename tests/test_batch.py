"""Batch runs: bit-identical per pair whatever the batching, isolated divergence, no
recompilation, tidy table and CSV. Short horizons and two lanes keep compiles cheap."""

import functools
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxquad import batch
from jaxquad.batch import engine
from jaxquad.control.params import default_design, ptcm_gains
from jaxquad.control.ptcm import PTCMParams, ptcm
from jaxquad.plant.family import DisturbanceFamily
from jaxquad.sim.closed_loop import SimConfig

CFG = SimConfig(dt=1e-3, duration=0.1, windows=((0.0, 0.1), (0.05, 0.1)))
FAMILY = DisturbanceFamily(x0_pos=0.1, x0_ang=0.05)
CTRL = ptcm()
PARAMS = PTCMParams(ptcm_gains(jnp.float32), default_design(jnp.float32))
GAINS = batch.grid_gains(PARAMS.gains, {"lam_z": [30.0, 48.0]})
SEEDS = np.arange(6)
run = functools.partial(batch.run, CTRL, PARAMS, family=FAMILY, cfg=CFG, lanes=2, progress=False)

# bit for bit across chunkings, lane widths, devices and programs: as users compile it
pytestmark = pytest.mark.optimized


def exploding(gains):
    """A gain set that leaves the envelope within the horizon (negative sliding slopes)."""
    return gains._replace(lam=-200.0 * jnp.ones_like(gains.lam))


def take(tree, i):
    return jax.tree.map(lambda a: a[i], tree)


def assert_rows_equal(a, b, rows_a=slice(None), rows_b=slice(None)):
    assert a.columns == b.columns
    for c in a.columns:
        np.testing.assert_array_equal(a[c][rows_a], b[c][rows_b], err_msg=c)


@pytest.fixture(scope="module")
def ref():
    """Seeds 0..5 x 2 gain sets in a single chunk of 12 pairs."""
    return run(GAINS, SEEDS)


def test_same_pair_bit_identical_whatever_batch_and_chunk(ref):
    assert ref.info["n_chunks"] == 1 and len(ref) == 12
    assert_rows_equal(run(GAINS, SEEDS), ref)  # reproducible across calls
    small = run(GAINS, SEEDS, chunk_size=2)
    assert small.info["n_chunks"] == 6
    assert_rows_equal(small, ref)
    alone = run(GAINS, [3], chunk_size=2)  # seed 3 alone, padded
    assert_rows_equal(alone, ref, rows_b=ref["seed"] == 3)


def test_a_single_run_is_bit_identical_to_its_lane_in_a_batch(ref):
    """The default width of one run is 2 lanes, not 1 (which XLA:CPU rounds differently)."""
    gains = jax.tree.map(lambda a: a[:1], GAINS)
    alone = batch.run(CTRL, PARAMS, gains, [3], family=FAMILY, cfg=CFG, progress=False)
    assert alone.info["lanes"] == 2
    assert_rows_equal(alone, ref, rows_b=(ref["seed"] == 3) & (ref["gain_index"] == 0))
    with pytest.raises(ValueError, match="lanes must be >= 2"):
        batch.run(CTRL, PARAMS, gains, [3], family=FAMILY, cfg=CFG, lanes=1, progress=False)


def test_same_pair_bit_identical_whatever_lane_width(ref):
    """No operation mixes lanes: 5 lanes (padded) and the default width (12) agree with 2."""
    for lanes in (5, None):
        r = batch.run(
            CTRL, PARAMS, GAINS, SEEDS, family=FAMILY, cfg=CFG, lanes=lanes, progress=False
        )
        assert r.info["lanes"] == (lanes or 12)
        assert_rows_equal(r, ref)


@pytest.mark.parametrize("which", ["ptcm", "cmtc"])
def test_lanes_match_unbatched_rollouts(which):
    """Each lane of the batch engine computes what the unbatched rollout of its own
    scenario and gains computes (measurement noise on, to cover the per-lane keys)."""
    from jaxquad.control.cmtc import CMTCParams, cmtc
    from jaxquad.control.params import cmtc_gains
    from jaxquad.plant.family import sample_scenario
    from jaxquad.plant.scenario import paper_scenario
    from jaxquad.sim.closed_loop import rollout

    if which == "ptcm":
        ctrl, params, gains = CTRL, PARAMS, GAINS
    else:
        ctrl = cmtc()
        params = CMTCParams(cmtc_gains(jnp.float32), default_design(jnp.float32))
        gains = batch.grid_gains(params.gains, {"beta_x": [0.5, 1.0]})
    family = FAMILY.__class__(**{**vars(FAMILY), "noise_pos": 1e-3, "noise_rate": 1e-2})
    cfg = CFG._replace(noise=True)
    r = batch.run(ctrl, params, gains, SEEDS[:3], family=family, cfg=cfg, lanes=4, progress=False)
    base = paper_scenario(jnp.float32)
    one = jax.jit(
        lambda seed, g: rollout(
            ctrl,
            params._replace(gains=g),
            sample_scenario(jax.random.key(seed), base, family),
            cfg,
        )[0]
    )
    for row in range(len(r)):
        m = one(np.int32(r["seed"][row]), take(gains, r["gain_index"][row]))
        for name, a in m._asdict().items():
            np.testing.assert_allclose(
                r.metrics[name][row], np.asarray(a), rtol=2e-5, atol=1e-6, err_msg=name
            )


def test_two_host_devices_bit_identical(ref, tmp_path):
    out = tmp_path / "two.npz"
    code = textwrap.dedent(f"""
        import sys, numpy as np, jax
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        import test_batch as t
        assert len(jax.devices()) == 2
        r = t.run(t.GAINS, t.SEEDS, chunk_size=4)
        assert r.info["n_devices"] == 2, r.info
        np.savez({str(out)!r}, **r.data)
    """)
    env = dict(
        os.environ,
        XLA_FLAGS="--xla_force_host_platform_device_count=2",
        JAX_ENABLE_X64="1",
        JAX_PLATFORMS="cpu",
    )
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    two = np.load(out)
    assert tuple(two.files) == ref.columns
    for c in ref.columns:
        np.testing.assert_array_equal(two[c], ref[c], err_msg=c)


def test_divergence_is_isolated(ref):
    good = take(GAINS, 1)
    mixed = run(batch.stack_gains([good, exploding(good)]), SEEDS[:4], chunk_size=2)
    bad = mixed["gain_index"] == 1
    assert np.all(mixed["diverged"][bad]) and not np.any(mixed["diverged"][~bad])
    assert np.all(mixed["t_diverged"][bad] <= CFG.duration)
    assert np.all(np.isinf(mixed["t_diverged"][~bad]))
    healthy = (ref["gain_index"] == 1) & (ref["seed"] < 4)
    for k in ref.columns[2 + len(ref.gain_columns) :]:  # every metric column
        np.testing.assert_array_equal(mixed[k][~bad], ref[k][healthy], err_msg=k)
    # zipped pairs: one exploding pair among healthy ones
    zipped = run(
        batch.stack_gains([good, exploding(good), good]), [0, 1, 2], mode="zip", chunk_size=2
    )
    assert list(zipped["diverged"]) == [False, True, False]
    for k in ("rmse_x@0-0.1", "effort_u1@0.05-0.1"):
        np.testing.assert_array_equal(zipped[k][[0, 2]], ref[k][healthy][[0, 2]], err_msg=k)
    summary = mixed.summary()
    values = np.stack([summary[c].astype(np.float64) for c in summary.columns])
    assert not np.any(np.isnan(values))
    assert list(summary["diverged_frac"]) == [0.0, 1.0] and list(summary["n_runs"]) == [4, 4]
    assert np.isinf(summary["rmse_x@0-0.1:mean"][1]) and np.isfinite(
        summary["rmse_x@0-0.1:mean"][0]
    )


def test_no_recompilation_with_new_gain_values():
    run(GAINS, SEEDS, chunk_size=2)
    before = batch.cache_info()
    new = GAINS._replace(lam=GAINS.lam * 1.1, gamma_f=GAINS.gamma_f * 0.5)
    run(new, [11, 12, 13], chunk_size=2)
    run(batch.stack_gains([take(new, 0)] * 3), [4, 5], chunk_size=2)  # other G and seeds
    assert batch.cache_info() == before


def test_rebuilt_controller_and_config_reuse_the_program(ref):
    """Controllers and configs are compared by value: a freshly built ``ptcm()`` and an equal
    ``SimConfig`` (windows as lists) compile nothing new, twice."""
    assert ptcm() == CTRL and hash(ptcm()) == hash(CTRL) and ptcm() is not CTRL
    cfg = SimConfig(dt=1e-3, duration=0.1, windows=[[0, 0.1], [0.05, 0.1]])
    assert cfg == CFG and hash(cfg) == hash(CFG)
    before = batch.cache_info()["compiles"]
    for _ in range(2):
        r = batch.run(ptcm(), PARAMS, GAINS, SEEDS, family=FAMILY, cfg=cfg, lanes=2, progress=False)
        assert_rows_equal(r, ref)
    assert batch.cache_info()["compiles"] == before


def test_program_cache_is_a_bounded_lru(monkeypatch):
    monkeypatch.setattr(engine, "_CACHE", type(engine._CACHE)())
    monkeypatch.setattr(engine, "CACHE_SIZE", 3)
    for k in range(3):
        engine._cache_put(k, f"program {k}")
    assert engine._cache_get(0) == "program 0"  # 0 becomes the most recently used
    engine._cache_put(3, "program 3")
    assert list(engine._CACHE) == [2, 0, 3]  # the least recently used (1) evicted
    for k in range(4, 9):
        engine._cache_put(k, f"program {k}")
        assert batch.cache_info()["entries"] == 3
    assert list(engine._CACHE) == [6, 7, 8] and engine._cache_get(1) is None
    assert batch.cache_info()["maxsize"] == 3


def test_real_cache_within_bound():
    info = batch.cache_info()
    assert info["entries"] <= info["maxsize"] == batch.CACHE_SIZE


@pytest.mark.parametrize(
    "family, field",
    [
        (DisturbanceFamily(dm_amp=(1.0, 2.8)), "dm_amp"),  # m(t) reaches 0
        (DisturbanceFamily(dIxy_amp=(0.01, 0.05)), "dIxy_amp"),
        (DisturbanceFamily(dIz_amp=(0.01, 0.05)), "dIz_amp"),
    ],
)
def test_family_that_can_zero_mass_or_inertia_rejected(family, field):
    """Rejected at batch.run, before anything is compiled."""
    before = batch.cache_info()["compiles"]
    with pytest.raises(ValueError, match=field):
        batch.run(CTRL, PARAMS, GAINS, [0], family=family, cfg=CFG, lanes=2, progress=False)
    assert batch.cache_info()["compiles"] == before


def test_grid_and_zip_shapes():
    g3 = batch.grid_gains(PARAMS.gains, {"lam_z": [30.0, 40.0, 48.0]})
    grid = run(g3, [7, 8], chunk_size=2)
    assert len(grid) == 6
    assert list(grid["gain_index"]) == [0, 0, 1, 1, 2, 2] and list(grid["seed"]) == [7, 8] * 3
    np.testing.assert_array_equal(grid["lam_z"], np.repeat([30.0, 40.0, 48.0], 2))
    zipped = run(g3, [7, 8, 9], mode="zip", chunk_size=2)
    assert list(zipped["gain_index"]) == [0, 1, 2] and list(zipped["seed"]) == [7, 8, 9]
    with pytest.raises(ValueError, match="zip"):
        run(g3, [7, 8], mode="zip")
    for c in (
        "lam_z",
        "gamma_f_x",
        "vartheta_psi",
        "rmse_x@0-0.1",
        "max_abs_phi@0.05-0.1",
        "chattering_u2@0.05-0.1",
        "effort_u1@0-0.1",
        "saturated_steps@0-0.1",
        "samples@0.05-0.1",
        "diverged",
        "t_diverged",
    ):
        assert c in grid.columns, c
    assert grid.gain_columns[0] == "lam_z" and len(grid.gain_columns) == 8 * 6
    np.testing.assert_array_equal(grid["samples@0.05-0.1"], 50)


def test_grid_gains_overrides():
    g = batch.grid_gains(PARAMS.gains, {"lam": [1.0, np.arange(6.0)], "gamma_f_x": [3.0, 4.0]})
    assert g.lam.shape == (4, 6) and g.lam.dtype == PARAMS.gains.lam.dtype
    np.testing.assert_array_equal(g.lam[0], np.ones(6))
    np.testing.assert_array_equal(g.lam[2], np.arange(6.0))
    np.testing.assert_array_equal(g.gamma_f[:, 4], [3, 4, 3, 4])
    np.testing.assert_array_equal(
        g.gamma_f[:, :4], np.broadcast_to(PARAMS.gains.gamma_f[:4], (4, 4))
    )
    with pytest.raises(ValueError, match="lam_w"):
        batch.grid_gains(PARAMS.gains, {"lam_w": [1.0]})


def test_csv_round_trip(ref, tmp_path):
    path = tmp_path / "runs.csv"
    path.write_text("old")
    ref.to_csv(path)
    back = batch.read_csv(path)
    assert tuple(back) == ref.columns
    for c in ref.columns:
        np.testing.assert_array_equal(back[c].astype(ref[c].dtype), ref[c], err_msg=c)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs.csv"]  # no temp file left
    summary = ref.summary()
    summary.to_csv(tmp_path / "summary.csv")
    back = batch.read_csv(tmp_path / "summary.csv")
    np.testing.assert_array_equal(back["n_runs"], [6, 6])
    rec = ref.rows()
    assert len(rec) == 12 and rec["rmse_x@0-0.1"][4] == ref["rmse_x@0-0.1"][4]


def test_summary_statistics(ref):
    s = ref.summary(["rmse_z@0-0.1"])
    assert s.columns[:2] == ("gain_index", "lam_z")
    v = ref["rmse_z@0-0.1"][ref["gain_index"] == 1].astype(np.float64)
    assert s["rmse_z@0-0.1:mean"][1] == pytest.approx(v.mean(), rel=1e-12)
    assert s["rmse_z@0-0.1:p95"][1] == pytest.approx(np.quantile(v, 0.95), rel=1e-12)
    assert s["rmse_z@0-0.1:max"][1] == v.max()


def test_float64(ref):
    params64 = PTCMParams(ptcm_gains(jnp.float64), default_design(jnp.float64))
    r = batch.run(
        CTRL,
        params64,
        GAINS,
        SEEDS[:2],
        family=FAMILY,
        cfg=CFG,
        lanes=2,
        progress=False,
        dtype=jnp.float64,
        chunk_size=2,
    )
    assert r["rmse_x@0-0.1"].dtype == np.float64 and r.info["dtype"] == "float64"
    assert r["lam_z"].dtype == np.float64
    rows = ref["seed"] < 2
    np.testing.assert_allclose(r["rmse_x@0-0.1"], ref["rmse_x@0-0.1"][rows], rtol=1e-3)
    jax.config.update("jax_enable_x64", False)
    try:
        with pytest.raises(ValueError, match="jax_enable_x64"):
            run(GAINS, [0], dtype=jnp.float64)
    finally:
        jax.config.update("jax_enable_x64", True)


def test_trajectories_only_for_requested_runs(ref):
    cfg = CFG._replace(decimate=10)
    r = run(GAINS, SEEDS, chunk_size=2, cfg=cfg, trajectories_for=[(3, 1)])
    assert list(r.trajectories) == [(3, 1)]
    traj = r.trajectories[(3, 1)]
    assert traj["X"].shape == (10, 12) and traj["u"].shape == (10, 4)
    np.testing.assert_allclose(traj["t"], np.arange(10) * 0.01, atol=1e-6)
    assert_rows_equal(r, ref)  # the batch itself stayed metrics-only and unchanged
    with pytest.raises(ValueError, match="decimate"):
        run(GAINS, [0], trajectories_for=[(0, 0)])
    with pytest.raises(ValueError, match="gain_index"):
        run(GAINS, [0], chunk_size=2, cfg=cfg, trajectories_for=[(0, 5)])


def test_trajectories_for_a_list_of_seeds_equal_trajectories_for():
    """batch.trajectories is the program of trajectories_for: the same arrays, stacked."""
    cfg = CFG._replace(decimate=10)
    r = run(GAINS, SEEDS, chunk_size=2, cfg=cfg, trajectories_for=[(3, 1), (5, 1)])
    tr = batch.trajectories(CTRL, PARAMS, [3, 5], GAINS, gain_index=1, family=FAMILY, cfg=cfg)
    assert tr["X"].shape == (2, 10, 12) and tr["e"].shape == (2, 10, 6)
    for k, seed in enumerate((3, 5)):
        for name, a in r.trajectories[(seed, 1)]._asdict().items():
            np.testing.assert_array_equal(tr[name][k], a, err_msg=name)
    with pytest.raises(ValueError, match="decimate"):
        batch.trajectories(CTRL, PARAMS, [0], family=FAMILY, cfg=CFG)
    with pytest.raises(ValueError, match="seeds"):
        batch.trajectories(CTRL, PARAMS, [], family=FAMILY, cfg=cfg)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(seeds=[-1]), "seed"),
        (dict(seeds=[]), "seeds"),
        (dict(seeds=[0.5]), "seeds"),
        (dict(mode="pairs"), "mode"),
        (dict(dtype=jnp.float16), "dtype"),
        (dict(gain_sets=GAINS._replace(lam=GAINS.lam[:, :3])), "gain_sets.lam"),
    ],
)
def test_invalid_arguments(kwargs, match):
    args = dict(gain_sets=GAINS, seeds=[0]) | kwargs
    with pytest.raises(ValueError, match=match):
        run(args.pop("gain_sets"), args.pop("seeds"), **args)
