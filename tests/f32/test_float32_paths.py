"""The default user path, in-process: x64 off, float32 everywhere (run with
``JAXQUAD_TEST_X64=0 pytest tests/f32``; the top-level conftest then leaves x64 off).

* 0.5-s PTCM and CMTC rollouts stay finite and follow a float64 reference computed by
  ``rollouts.py`` in a subprocess (x64 on there);
* ``batch.run`` over a few seeds of the paper member gives the unbatched rollout's metrics;
* ``load_config(None, {"sim.dtype": "float32"})`` builds float32 pytrees and leaves x64 off.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from rollouts import CFG, short_rollout

from jaxquad import batch
from jaxquad.config import load_config
from jaxquad.control.ptcm import PTCMParams, ptcm
from jaxquad.plant.family import DisturbanceFamily

HERE = Path(__file__).parent
NAMES = ("ptcm", "cmtc")
# float32 vs float64 over 0.5 s, measured on commit 41c7cfe (max over the decimated
# trajectory of |X32 - X64| / max|X64| per state; PTCM is the worse of the two):
#   positions, angles 3.1e-5 (phi), rates 3.8e-5 (phi'), inputs 6.7e-5 (u2), RMS 2e-5.
# Bounds ~3x those; re-measure with tests/f32/rollouts.py after a numerics change.
REL_POS_ANG = 1e-4
REL_RATES = 1.2e-4
REL_U = 2e-4
REL_RMSE = 1e-4


@pytest.fixture(scope="module")
def f64_reference():
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAXQUAD_TEST_X64="1")
    env["PYTHONPATH"] = os.pathsep.join(
        [str(HERE), str(HERE.parents[1]), env.get("PYTHONPATH", "")]
    )
    p = subprocess.run(
        [sys.executable, str(HERE / "rollouts.py"), *NAMES],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    return {
        k: {f: np.asarray(a, np.float64) for f, a in v.items()}
        for k, v in json.loads(p.stdout).items()
    }


@pytest.fixture(scope="module")
def f32_runs():
    return {name: short_rollout(name, jnp.float32) for name in NAMES}


def test_x64_is_off():
    assert not jax.config.jax_enable_x64
    assert jnp.asarray(1.0).dtype == jnp.float32


@pytest.mark.parametrize("name", NAMES)
def test_short_rollout_follows_float64(name, f32_runs, f64_reference):
    r, ref = f32_runs[name], f64_reference[name]
    m, tr = r["metrics"], r["traj"]
    assert tr["X"].dtype == np.float32 and m["rmse"].dtype == np.float32
    assert not bool(m["diverged"])
    for k in ("X", "u", "e", "s"):
        assert np.all(np.isfinite(tr[k])), k
    X, X64 = tr["X"].astype(np.float64), ref["X"]
    scale = np.abs(X64).max(0) + 1e-3
    rel = np.abs(X - X64).max(0) / scale
    assert np.all(rel[:6] <= REL_POS_ANG), rel[:6]
    assert np.all(rel[6:] <= REL_RATES), rel[6:]
    rel_u = np.abs(tr["u"].astype(np.float64) - ref["u"]).max(0) / (np.abs(ref["u"]).max(0) + 1e-3)
    assert np.all(rel_u <= REL_U), rel_u
    np.testing.assert_allclose(m["rmse"], ref["rmse"], rtol=REL_RMSE)


def test_batch_run_few_seeds_matches_rollout(f32_runs, f64_reference):
    """The paper member for every seed: each row carries the unbatched float32 metrics (README:
    lanes match rollouts to 2e-5 relative in float32) and tracks the float64 reference."""
    cfg = load_config(None, {"sim.dtype": "float32"})
    params = PTCMParams(cfg.ptcm_gains(), cfg.design_tree())
    res = batch.run(
        ptcm(),
        params,
        None,
        seeds=[0, 1, 2],
        family=DisturbanceFamily(deterministic=True),
        cfg=CFG._replace(decimate=0),
        progress=False,
    )
    assert len(res) == 3
    assert not np.any(res["diverged"])
    axes = ("z", "phi", "theta", "psi", "x", "y")
    got = np.array([[res[f"rmse_{a}@0.25-0.5"][i] for a in axes] for i in range(3)])
    assert got.dtype == np.float32
    want = f32_runs["ptcm"]["metrics"]["rmse"][1]
    np.testing.assert_allclose(got, np.broadcast_to(want, got.shape), rtol=2e-5)
    np.testing.assert_allclose(
        got, np.broadcast_to(f64_reference["ptcm"]["rmse"][1], got.shape), rtol=REL_RMSE
    )


def test_load_config_float32():
    cfg = load_config(None, {"sim.dtype": "float32"})
    assert cfg.sim.dtype == "float32" and cfg.dtype == jnp.float32
    trees = (cfg.scenario(), cfg.ptcm_gains(), cfg.cmtc_gains(), cfg.design_tree())
    for leaf in jax.tree.leaves(trees):
        if jnp.issubdtype(leaf.dtype, jnp.floating):
            assert leaf.dtype == jnp.float32, leaf
    assert not jax.config.jax_enable_x64  # building float32 pytrees switches nothing on


def test_gradient_step_under_float32_warns_nothing_and_matches_a_hand_adam_step():
    """The optax loop's step with x64 off (the tuner's default): no dtype warning (the
    gradient arrives as float64 NumPy; optax used to cast it back with ``astype``), and the
    first Adam step is ``-lr sign(g)`` up to Adam's eps (a hand computation)."""
    import warnings

    from jaxquad.tune import objective, strategies

    x0 = np.array([0.3, -0.1, 0.2])
    s = strategies.Gradient(x0, x0 - 2, x0 + 2, "adam", 0.03, 10.0, 10.0, 1.0)
    z = np.zeros((1, 4))
    a = objective.Assessment(np.zeros(1), z, z, np.zeros(1), np.zeros(1), np.zeros(1))
    g = np.array([0.1, -0.2, 3.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        st = s.init()
        st = s.tell(st, s.ask(st, 0.0), strategies.Told(a, 0.0, np.zeros(4), g))
    np.testing.assert_allclose(st["theta"], x0 - 0.03 * np.sign(g), rtol=0, atol=1e-6)
