"""``jaxquad sweep`` / ``jaxquad merge``: example configs parse, bad input exits 2 with
nothing written, and the smoke sweep's ``results.csv`` is bit-identical after ``kill -9`` +
``--resume``, across ``--shard`` + ``merge`` and across two ``jax.distributed`` processes.

Every run is a subprocess of the smoke config (one compiled program); they share the
suite's persistent JAX compilation cache (``JAXQUAD_TEST_JAX_CACHE``, conftest.py), so
only the first run of this file compiles.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from helpers import cli_env

import jaxquad as jq
from jaxquad.batch.table import read_csv
from jaxquad.cli import main
from jaxquad.jobs.record import to_toml
from jaxquad.stats import wilson
from jaxquad.sweep import load_sweep_config, parse_sweep_config, points
from jaxquad.sweep.outputs import resolved
from jaxquad.sweep.run import plan, select
from jaxquad.sweep.sets import make_base, point_sets
from jaxquad.sweep.space import _unit_sample, target

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "sweeps" / "sweep_smoke.toml"
EXAMPLES = sorted((ROOT / "sweeps").glob("sweep_*.toml"))


def _sweep(*args, env=None, **kw):
    cmd = [sys.executable, "-m", "jaxquad.cli", "sweep", *map(str, args), "--quiet"]
    return subprocess.Popen(cmd, env=env or cli_env(), cwd=ROOT, **kw)


def _ok(p, timeout=300):
    out, err = p.communicate(timeout=timeout)
    assert p.returncode == 0, (out, err)
    return out


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "ref"
    _ok(_sweep(SMOKE, "--out", out, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    return out


# --- configs and points (no simulation) --------------------------------------------------


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_example_configs_parse_and_generate_points(path):
    cfg, base_cfg = load_sweep_config(path)
    space = points(cfg)
    p = plan(cfg, len(space.values))
    assert len(space.values) == int(np.prod(space.shape)) and p.n_chunks >= 1
    assert sorted(select(p, (0, 2)) + select(p, (1, 2))) == list(range(p.n_chunks))
    for name in cfg.controllers:  # every point's pytrees build and pass the checks
        b = make_base(name, base_cfg, cfg.disturbance_family())
        tg = [target(q.name, cfg.controllers, "parameters") for q in cfg.parameters]
        sets = point_sets(b, tg, [q.mode for q in cfg.parameters], space.values)
        assert sets[0].lam.shape == (len(space.values), 6)
    # the resolved config reloads to itself (what --resume and merge compare)
    text = to_toml(resolved(cfg, base_cfg, p.chunk))
    again, base2 = parse_sweep_config(tomllib.loads(text))
    assert to_toml(resolved(again, base2, p.chunk)) == text


def test_points_grid_values_and_samples():
    base = {"sim": {"duration": 0.1}}
    cfg, _ = parse_sweep_config(
        {
            **base,
            "parameters": [
                {"name": "gains.lam.x", "grid": {"start": 1, "stop": 100, "num": 3, "log": True}},
                {"name": "family.gust_amp", "mode": "scale", "values": [1.0, 2.0]},
            ],
        }
    )
    s = points(cfg)
    assert s.shape == (3, 2)
    np.testing.assert_allclose(s.values[:, 0], [1, 1, 10, 10, 100, 100])
    np.testing.assert_allclose(s.values[:, 1], [1, 2] * 3)
    for method in ("random", "lhs", "sobol"):
        u = _unit_sample(method, 16, 3, seed=1)
        assert u.shape == (16, 3) and (0 <= u).all() and (u < 1).all()
        if method != "random":  # stratified: one point in each 1/16 of every axis
            assert all(len(set((u[:, j] * 16).astype(int))) == 16 for j in range(3))
    cfg, _ = parse_sweep_config(
        {
            "sample": {"method": "sobol", "n": 8, "seed": 0},
            "parameters": [{"name": "plant.m", "low": 2.0, "high": 3.0}],
        }
    )
    v = points(cfg).values[:, 0]
    assert v.shape == (8,) and v.min() >= 2.0 and v.max() < 3.0


def test_point_sets_apply_set_and_scale():
    cfg, base_cfg = parse_sweep_config(
        {
            "controllers": ["ptcm"],
            "parameters": [
                {"name": "gains.lam.x", "values": [7.0]},
                {"name": "gains.gamma_mu", "mode": "scale", "values": [2.0]},
                {"name": "design.s_scale.z", "values": [0.5]},
                {"name": "family.gust_amp", "mode": "scale", "values": [3.0]},
                {"name": "plant.m", "values": [3.0]},
            ],
        }
    )
    s = points(cfg)
    b = make_base("ptcm", base_cfg, cfg.disturbance_family())
    tg = [target(q.name, ["ptcm"], "p") for q in cfg.parameters]
    g, d, r, sc = point_sets(b, tg, [q.mode for q in cfg.parameters], s.values)
    assert g.lam[0, 4] == 7.0 and g.lam[0, 0] == np.float32(48)
    np.testing.assert_array_equal(g.gamma_mu[0], 2 * np.asarray(b.params.gains.gamma_mu))
    assert d.s_range[0, 0] == 1.0 and d.s.mean_lo[0, 0, 2] == 0.5
    np.testing.assert_allclose(r.gust_amp[0], [0.6, 1.8], rtol=1e-6)
    assert sc.plant.m[0] == 3.0 and sc.x0.shape == (1, 12)


BAD = {
    "malformed TOML": ("controllers = [", "malformed TOML"),
    "unknown key": ("colour = 1", "colour"),
    "unknown section key": ("[sim]\nspeed = 1", "sim.speed"),
    "wrong type": ('seeds = "many"', "seeds"),
    "negative seed count": ("seeds = -4", "seeds"),
    "negative seed count table": ("seeds = {start = 0, count = -1}", "seeds"),
    "negative seed start": ("seeds = {start = -1, count = 2}", "seeds"),
    "unknown controller": ('controllers = ["pid"]', "controllers"),
    "no controller": ("controllers = []", "controllers"),
    "zero chunk": ("chunk = 0", "chunk"),
    "bad dtype": ('[sim]\ndtype = "float16"', "sim.dtype"),
    "bad window": ("[sim]\nduration = 1.0\nwindows = [[0.5, 2.0]]", "sim.windows"),
    "bad dt": ("[sim]\ndt = 0.5", "sim.dt"),
    "unknown family field": ("[family]\nwind = 2.0", "family"),
    "bad family range": ("[family]\ngust_amp = [0.6, 0.2]", "family"),
    "unknown parameter": ('[[parameters]]\nname = "gains.kappa"\nvalues = [1.0]', "parameters[0]"),
    "unknown kind": ('[[parameters]]\nname = "wind.x"\nvalues = [1.0]', "parameters[0]"),
    "unknown axis": ('[[parameters]]\nname = "gains.lam.w"\nvalues = [1.0]', "parameters[0]"),
    "cmtc lacks gamma_mu": (
        'controllers = ["cmtc"]\n[[parameters]]\nname = "gains.gamma_mu"\nvalues = [1.0]',
        "parameters[0]",
    ),
    "empty values": ('[[parameters]]\nname = "gains.lam"\nvalues = []', "parameters[0].values"),
    "empty grid": (
        '[[parameters]]\nname = "gains.lam"\ngrid = {start = 1, stop = 1, num = 3}',
        "parameters[0].grid",
    ),
    "zero grid num": (
        '[[parameters]]\nname = "gains.lam"\ngrid = {start = 1, stop = 2, num = 0}',
        "parameters[0].grid.num",
    ),
    "log grid at zero": (
        '[[parameters]]\nname = "gains.lam"\ngrid = {start = 0, stop = 2, num = 3, log = true}',
        "parameters[0].grid",
    ),
    "values and grid": (
        '[[parameters]]\nname = "gains.lam"\nvalues = [1.0]\ngrid = {start = 1, stop = 2, num = 2}',
        "parameters[0]",
    ),
    "empty sample range": (
        '[sample]\nn = 4\n[[parameters]]\nname = "gains.lam"\nlow = 2.0\nhigh = 1.0',
        "parameters[0].low",
    ),
    "bad sample method": (
        '[sample]\nmethod = "halton"\n[[parameters]]\nname = "gains.lam"\nlow = 1\nhigh = 2',
        "sample.method",
    ),
    "box without sample": (
        '[[parameters]]\nname = "gains.lam"\nlow = 1.0\nhigh = 2.0',
        "parameters[0].low",
    ),
    "swept twice": (
        '[[parameters]]\nname = "plant.m"\nvalues = [2]\n[[parameters]]\nname = "plant.m"\n'
        "values = [3]",
        "parameters[1].name",
    ),
    "negative gain at a point": (
        '[[parameters]]\nname = "gains.lam.x"\nvalues = [1.0, -1.0]',
        "parameters",
    ),
    "mass variation beyond the mass": (
        '[[parameters]]\nname = "plant.m"\nvalues = [1.0]',
        "parameters",
    ),
    "missing base config": ('base_config = "nowhere.toml"', "base_config"),
    "bad plot metric window": ("[plot]\nwindow = 5", "plot.window"),
}


@pytest.mark.parametrize("name", list(BAD))
def test_bad_config_exits_2_and_writes_nothing(name, tmp_path, capsys):
    text, field = BAD[name]
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text + "\n")
    out = tmp_path / "out"
    assert main(["sweep", str(cfg), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("jaxquad: error:"), err
    assert field in err, err
    assert not out.exists()


@pytest.mark.parametrize("shard", ["3/2", "1/0", "-1/2", "a/b", "2"])
def test_bad_shard_exits_2(shard, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["sweep", str(SMOKE), "--out", str(out), "--shard", shard]) == 2
    assert "--shard" in capsys.readouterr().err and not out.exists()


def test_bad_process_flags_exit_2(tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["sweep", str(SMOKE), "--out", str(out), "--coordinator", "127.0.0.1:1"]
    assert main(argv) == 2
    assert main([*argv, "--num-processes", "2", "--process-id", "2"]) == 2
    assert not out.exists()


# --- runs ----------------------------------------------------------------------------------


def test_smoke_outputs(reference):
    for f in ("results.csv", "summary.csv", "config.toml", "manifest.json", "heatmap.png"):
        assert (reference / f).stat().st_size > 0, f
    res = read_csv(reference / "results.csv")
    cfg, _ = load_sweep_config(reference / "config.toml")
    assert len(res["seed"]) == 6 * 2
    assert list(res)[:5] == ["controller", "point", "gains.lam.x", "gains.lam.y", "seed"]
    assert (res["controller"] == "ptcm").all() and "rmse_x@0.05-0.1" in res
    summ = read_csv(reference / "summary.csv")
    assert len(summ["point"]) == 6 and (summ["n_seeds"] == 2).all()
    lo, hi = wilson(summ["n_diverged"], summ["n_seeds"])
    np.testing.assert_allclose(summ["diverged_lo"], lo)
    m = res["rmse_x@0.05-0.1"].reshape(6, 2)
    np.testing.assert_allclose(summ["rmse_x@0.05-0.1:mean"], m.mean(1), rtol=1e-7)
    assert cfg.chunk == 2
    # results.parquet: the CSV's columns and values, typed (a float32 run: its float32)
    table = pq.read_table(reference / "results.parquet")
    assert table.column_names == list(res)
    for c, v in res.items():
        got = table.column(c).to_numpy()
        if v.dtype.kind == "f":
            assert got.dtype == np.float64, c
            np.testing.assert_array_equal(got.astype(np.float32), v.astype(np.float32), c)
        else:
            assert got.dtype == v.dtype or v.dtype.kind == "U", c
            np.testing.assert_array_equal(got.astype(v.dtype), v, err_msg=c)
    loaded = jq.load_results(reference)
    assert loaded.kind == "sweep" and list(loaded) == ["results"]
    assert loaded["results"].equals(table)


def test_library_sweep_equals_the_command(reference, tmp_path):
    """jaxquad.sweep.sweep, in a user's process (x64 off, like the command): with out the
    command's directory, results.csv byte for byte; with out=None the same table in memory
    and nothing left on disk."""
    import jaxquad.sweep as js

    out = tmp_path / "lib"
    code = f"""
import tempfile, pathlib, numpy as np, jaxquad.sweep as js
cfg, base = js.load_sweep_config({str(SMOKE)!r})
before = set(pathlib.Path(tempfile.gettempdir()).glob("jaxquad-sweep-*"))
mem = js.sweep(cfg, base)
assert set(pathlib.Path(tempfile.gettempdir()).glob("jaxquad-sweep-*")) == before
disk = js.sweep(cfg, base, {str(out)!r})
for c in mem.results.columns:
    np.testing.assert_array_equal(mem.results[c], disk.results[c], err_msg=c)
assert mem.figure.axes and mem.space.shape == (3, 2) and len(mem.summary) == 6
"""
    p = subprocess.run([sys.executable, "-c", code], env=cli_env(), cwd=ROOT, capture_output=True)
    assert p.returncode == 0, p.stderr.decode()[-3000:]
    for f in ("results.csv", "results.parquet", "summary.csv", "config.toml"):
        assert (out / f).read_bytes() == (reference / f).read_bytes(), f
    assert (out / "heatmap.png").stat().st_size > 0
    cfg, base = load_sweep_config(SMOKE)
    with pytest.raises(jq.ConfigError, match="empty"):  # checked before anything runs
        js.sweep(cfg, base, out)


def test_nonempty_dir_needs_resume_or_force(reference, tmp_path, capsys):
    assert main(["sweep", str(SMOKE), "--out", str(reference)]) == 2
    other = tmp_path / "other.toml"
    other.write_text(SMOKE.read_text().replace("count = 2", "count = 3"))
    assert main(["sweep", str(other), "--out", str(reference), "--resume"]) == 2
    assert "different sweep" in capsys.readouterr().err


def test_kill_9_then_resume_is_bit_identical(reference, tmp_path):
    out = tmp_path / "killed"
    env = cli_env(JAXQUAD_SWEEP_CHUNK_PAUSE="2")
    p = _sweep(SMOKE, "--out", out, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    first = out / "chunks" / "chunk_00000.npz"
    deadline = time.monotonic() + 240
    while not first.exists() and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert p.returncode == -signal.SIGKILL
    done = sorted((out / "chunks").glob("*.npz"))
    assert 1 <= len(done) < 3 and not (out / "results.csv").exists()
    before = {f.name: (f.stat().st_mtime_ns, f.read_bytes()) for f in done}
    _ok(_sweep(SMOKE, "--out", out, "--resume", stdout=subprocess.PIPE, stderr=subprocess.PIPE))
    for f in ("results.csv", "results.parquet", "summary.csv"):
        assert (out / f).read_bytes() == (reference / f).read_bytes(), f
    # resumed, not restarted: the chunks on disk were not written again, the rest were run
    after = {f.name: (f.stat().st_mtime_ns, f.read_bytes()) for f in done}
    assert after == before
    man = json.loads((out / "manifest.json").read_text())
    assert (man["chunks_skipped"], man["chunks_run"]) == (len(done), 3 - len(done))


def test_shards_merge_to_the_unsharded_table(reference, tmp_path, capsys):
    dirs = [tmp_path / f"s{i}" for i in range(2)]
    procs = [
        _sweep(
            SMOKE, "--out", d, "--shard", f"{i}/2", stdout=subprocess.PIPE, stderr=subprocess.PIPE
        )
        for i, d in enumerate(dirs)
    ]
    for p in procs:
        _ok(p)
    n = [len(read_csv(d / "results.csv")["seed"]) for d in dirs]
    assert n == [8, 4] and not (dirs[0] / "summary.csv").exists()
    assert main(["merge", str(dirs[0]), "--out", str(tmp_path / "partial")]) == 2
    assert "missing" in capsys.readouterr().err and not (tmp_path / "partial").exists()
    merged = tmp_path / "merged"
    assert main(["merge", *map(str, dirs), "--out", str(merged)]) == 0
    for f in ("results.csv", "results.parquet", "summary.csv"):
        assert (merged / f).read_bytes() == (reference / f).read_bytes(), f
    assert (merged / "heatmap.png").exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


_PROBE = """
import sys, jax
jax.distributed.initialize(sys.argv[1], 2, int(sys.argv[2]))
print(jax.process_count())
jax.distributed.shutdown()
"""


def _skip_unless_distributed_starts(tmp_path):
    """Skip only when two processes cannot start ``jax.distributed`` on this machine (seen
    before the sweep runs, so a sweep that fails under it fails the test)."""
    import jax

    if not hasattr(jax, "distributed"):
        pytest.skip("jax.distributed is not available in this JAX")
    addr = f"127.0.0.1:{_free_port()}"
    probes = [
        subprocess.Popen(
            [sys.executable, "-c", _PROBE, addr, str(i)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=cli_env(),
        )
        for i in range(2)
    ]
    try:
        outs = [p.communicate(timeout=120) for p in probes]
    except subprocess.TimeoutExpired:
        for p in probes:
            p.kill()
        pytest.skip("jax.distributed did not start on this machine within 120 s")
    if any(p.returncode for p in probes) or [o.strip() for o, _ in outs] != ["2", "2"]:
        err = (outs[0][1] or outs[1][1]).strip().splitlines()[-1:]
        pytest.skip(f"jax.distributed cannot start on this machine: {err}")


def test_two_jax_distributed_processes(reference, tmp_path):
    _skip_unless_distributed_starts(tmp_path)
    out = tmp_path / "dist"
    port = _free_port()
    procs = [
        _sweep(
            SMOKE,
            "--out",
            out,
            "--coordinator",
            f"127.0.0.1:{port}",
            "--num-processes",
            "2",
            "--process-id",
            str(i),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs  # the runtime started: a failure fails
    for f in ("results.csv", "summary.csv"):
        assert (out / f).read_bytes() == (reference / f).read_bytes(), f
