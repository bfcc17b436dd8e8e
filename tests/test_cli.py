"""``jaxquad simulate``: outputs on success, and bad input -> exit 2, one line, nothing written.

Successful runs call :func:`jaxquad.cli.main` in-process (short horizons); the real entry
points (``python -m jaxquad.cli`` and the ``jaxquad`` console script) run as subprocesses on
bad input, where no simulation is compiled.
"""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxquad.cli import main

AXES = {"z", "phi", "theta", "psi", "x", "y"}
INPUTS = {"u1", "u2", "u3", "u4"}
FIGURES = (
    "position_errors",
    "attitude_errors",
    "position_tracking",
    "attitude_tracking",
    "controls",
    "path3d_0-4",
)


def listing(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def check_entry(entry, windows):
    assert set(entry) == {"windows", "diverged", "t_diverged"}
    assert set(entry["windows"]) == set(windows)
    for w in windows:
        win = entry["windows"][w]
        assert set(win) == {"rmse", "max_abs", "chattering"}
        assert set(win["rmse"]) == AXES
        assert set(win["max_abs"]) == AXES
        assert set(win["chattering"]) == INPUTS
        for group in win.values():
            for v in group.values():
                assert isinstance(v, float) and math.isfinite(v) and v >= 0.0
        for a in AXES:
            assert win["rmse"][a] <= win["max_abs"][a] * (1 + 1e-9)
    assert isinstance(entry["diverged"], bool)
    assert entry["t_diverged"] is None or isinstance(entry["t_diverged"], float)
    assert (entry["t_diverged"] is None) == (not entry["diverged"])


def check_controller_dir(d: Path, duration: str, n_samples: int):
    for f in FIGURES + (f"path3d_0-{duration}",):
        p = d / f"{f}.png"
        assert p.is_file(), p
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with np.load(d / "trajectory.npz") as z:
        for k in ("t", "X", "X_d", "u", "e", "s", "phi_d", "theta_d"):
            assert k in z.files, k
            assert np.all(np.isfinite(z[k])), k
        assert z["t"].shape == (n_samples,)
        assert z["X"].shape == (n_samples, 12)
        assert z["X_d"].shape == (n_samples, 6)
        assert z["u"].shape == (n_samples, 4)
        assert z["e"].shape == (n_samples, 6)
        # e = X_d - X (phi, theta: the filtered Eq. 10 command, not stored; skip them)
        idx = [0, 3, 4, 5]
        np.testing.assert_allclose(z["e"][:, idx], z["X_d"][:, idx] - z["X"][:, idx], atol=1e-6)


def test_simulate_ptcm_writes_documented_outputs(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["simulate", "--controller", "ptcm", "--duration", "0.5", "--out", str(out)])
    assert rc == 0
    cap = capsys.readouterr()
    assert cap.err == ""
    assert "ptcm" in cap.out and str(out) in cap.out
    assert listing(tmp_path) == {"run"} | {f"run/{p}" for p in listing(out)}  # no temp left
    assert {p.name for p in out.iterdir()} == {"metrics.json", "ptcm"}
    data = json.loads((out / "metrics.json").read_text())
    assert set(data) == {"ptcm"}
    check_entry(data["ptcm"], ["0-0.5"])
    assert data["ptcm"]["diverged"] is False and data["ptcm"]["t_diverged"] is None
    check_controller_dir(out / "ptcm", "0.5", 50)  # 100 Hz trajectory


def test_simulate_both_short_float32(tmp_path, capsys):
    out = tmp_path / "a" / "b"  # missing parents are created
    argv = ["simulate", "--controller", "both", "--duration", "0.3", "--dt", "0.002"]
    rc = main(argv + ["--dtype", "float32", "--out", str(out)])
    assert rc == 0
    assert capsys.readouterr().err == ""
    data = json.loads((out / "metrics.json").read_text())
    assert set(data) == {"ptcm", "cmtc"}
    for name in ("ptcm", "cmtc"):
        check_entry(data[name], ["0-0.3"])
        check_controller_dir(out / name, "0.3", 30)
    with np.load(out / "ptcm" / "trajectory.npz") as z:
        assert z["X"].dtype == np.float32
        traj = {k: z[k] for k in z.files}
    from matplotlib.figure import Figure

    from jaxquad.report.figures import paper_figures

    figs = paper_figures("ptcm", traj)  # the figures simulate saved, as Figure objects
    assert {f"{k}.png" for k in figs} == {p.name for p in (out / "ptcm").glob("*.png")}
    assert all(isinstance(f, Figure) for f in figs.values())


def test_simulate_longer_than_10s_has_two_windows(tmp_path):
    """Windows are [0, T] and [10, T] once T > 10 s (coarse dt keeps this quick)."""
    out = tmp_path / "o"
    cfg = tmp_path / "c.toml"
    cfg.write_text('[sim]\ndt = 0.01\nduration = 10.5\ntrajectory_hz = 10.0\ndtype = "float32"\n')
    rc = main(["simulate", "--controller", "cmtc", "--config", str(cfg), "--out", str(out)])
    assert rc == 0
    data = json.loads((out / "metrics.json").read_text())
    check_entry(data["cmtc"], ["0-10.5", "10-10.5"])


# --------------------------------------------------------------------------------------------
# bad input
# --------------------------------------------------------------------------------------------
TOML_CASES = {
    "malformed": ("[sim\ndt = \n", "malformed TOML"),
    "unknown_key": ("[sim]\nfoo = 1\n", "sim.foo"),
    "unknown_section": ("[simulation]\ndt = 0.001\n", "simulation"),
    "N_above_1": ("[ptcm]\nN = [0.11, 1.5, 0.18, 0.12, 0.08, 0.15]\n", "ptcm.N"),
    "N_zero": ("[ptcm]\nN = [0.11, 0.78, 0.0, 0.12, 0.08, 0.15]\n", "ptcm.N"),
    "lam_length": ("[ptcm]\nlam = [1, 2, 3]\n", "ptcm.lam"),
    "dt_toml": ("[sim]\ndt = 0.05\n", "sim.dt"),
    "dtype_toml": ('[sim]\ndtype = "float16"\n', "sim.dtype"),
    "negative_gain": ("[cmtc]\nalpha = [1, 1, 1, 1, 1, -1]\n", "cmtc.alpha"),
    "sim_not_table": ("sim = 5\n", "sim"),
}

FLAG_CASES = {
    "unknown_controller": (["--controller", "pid"], "--controller"),
    "dt_zero": (["--dt", "0"], "sim.dt"),
    "dt_too_large": (["--dt", "0.05"], "sim.dt"),
    "dt_negative": (["--dt", "-0.001"], "sim.dt"),
    "dt_negative_eq": (["--dt=-0.001"], "sim.dt"),
    "dt_not_a_number": (["--dt", "abc"], "--dt"),
    "duration_zero": (["--duration", "0"], "sim.duration"),
    "duration_negative": (["--duration", "-2"], "sim.duration"),
    "dtype": (["--dtype", "float16"], "--dtype"),
    "config_missing": (["--config", "does-not-exist.toml"], "does-not-exist.toml"),
}


def assert_rejected(rc, err, field, tmp_path, before):
    assert rc == 2
    lines = err.strip("\n").split("\n")
    assert len(lines) == 1, err
    assert lines[0].startswith("jaxquad: error: "), err
    assert field in lines[0], (field, err)
    assert "Traceback" not in err
    assert not (tmp_path / "out").exists()
    assert listing(tmp_path) == before  # nothing written, no temporary folder left


@pytest.mark.parametrize("case", list(FLAG_CASES), ids=list(FLAG_CASES))
def test_bad_flags_exit_2(case, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    flags, field = FLAG_CASES[case]
    before = listing(tmp_path)
    rc = main(["simulate", "--duration", "0.01", *flags, "--out", str(tmp_path / "out")])
    cap = capsys.readouterr()
    assert_rejected(rc, cap.err, field, tmp_path, before)
    assert cap.out == ""


@pytest.mark.parametrize("case", list(TOML_CASES), ids=list(TOML_CASES))
def test_bad_config_exit_2(case, tmp_path, capsys):
    text, field = TOML_CASES[case]
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    before = listing(tmp_path)
    rc = main(["simulate", "--config", str(cfg), "--out", str(tmp_path / "out")])
    cap = capsys.readouterr()
    assert_rejected(rc, cap.err, field, tmp_path, before)
    if case == "malformed":
        assert str(cfg) in cap.err


@pytest.mark.parametrize("where", ["under_file", "is_file"])
def test_unwritable_out_exit_2(where, tmp_path, capsys):
    """An --out whose path runs through a regular file (works as root too)."""
    f = tmp_path / "afile"
    f.write_text("not a directory\n")
    target = f / "sub" if where == "under_file" else f
    before = listing(tmp_path)
    rc = main(["simulate", "--controller", "ptcm", "--duration", "0.01", "--out", str(target)])
    cap = capsys.readouterr()
    assert_rejected(rc, cap.err, "--out", tmp_path, before)
    assert f.read_text() == "not a directory\n"
    assert cap.out == ""  # rejected before any simulation starts


def test_missing_required_arguments_exit_2(tmp_path, capsys):
    for argv, field in ((["simulate", "--controller", "ptcm"], "--out"), ([], "command")):
        before = listing(tmp_path)
        rc = main(argv)
        assert_rejected(rc, capsys.readouterr().err, field, tmp_path, before)


@pytest.mark.parametrize("kind", ["directory", "not_utf8"])
def test_unreadable_config_exit_2(kind, tmp_path, capsys):
    """A --config that is a directory, or not UTF-8 text, is bad input like a missing one."""
    if kind == "directory":
        cfg = tmp_path / "conf.d"
        cfg.mkdir()
    else:
        cfg = tmp_path / "bin.toml"
        cfg.write_bytes(b"\xff\xfe\x00[sim]\n")
    before = listing(tmp_path)
    rc = main(["simulate", "--config", str(cfg), "--out", str(tmp_path / "out")])
    assert_rejected(rc, capsys.readouterr().err, str(cfg), tmp_path, before)


def test_duration_shorter_than_one_step(tmp_path, capsys):
    """0 < duration < dt would simulate zero steps: rejected with exit 2, one line naming
    sim.duration, nothing written (config.parse_config checks duration >= dt)."""
    before = listing(tmp_path)
    out = tmp_path / "out"
    rc = main(["simulate", "--controller", "cmtc", "--duration", "0.0004", "--out", str(out)])
    err = capsys.readouterr().err
    assert_rejected(rc, err, "sim.duration", tmp_path, before)
    assert "one step" in err
    rc = main(
        ["simulate", "--controller", "cmtc", "--duration", "0.0199", "--dt", "0.02"]
        + ["--out", str(out)]
    )
    assert_rejected(rc, capsys.readouterr().err, "sim.duration", tmp_path, before)


# --------------------------------------------------------------------------------------------
# the real entry points
# --------------------------------------------------------------------------------------------
def _run(cmd, cwd):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_module_entry_point_bad_controller(tmp_path):
    before = listing(tmp_path)
    cmd = [sys.executable, "-m", "jaxquad.cli", "simulate", "--controller", "lqr"]
    p = _run(cmd + ["--out", str(tmp_path / "out")], tmp_path)
    assert_rejected(p.returncode, p.stderr, "--controller", tmp_path, before)
    assert p.stdout == ""


def test_console_script_bad_config(tmp_path):
    script = Path(sys.executable).parent / "jaxquad"
    if not script.exists():
        pytest.skip("console script not installed next to the interpreter")
    cfg = tmp_path / "c.toml"
    cfg.write_text("[plant]\nm = -1.0\n")
    before = listing(tmp_path)
    p = _run(
        [str(script), "simulate", "--config", str(cfg), "--out", str(tmp_path / "out")], tmp_path
    )
    assert_rejected(p.returncode, p.stderr, "plant.m", tmp_path, before)


def test_bench_smoke(tmp_path):
    """`jaxquad bench` runs end to end on a tiny configuration and writes its JSON rows."""
    out = tmp_path / "bench.json"
    rc = main(
        [
            "bench",
            "--controllers",
            "cmtc",
            "--batches",
            "4",
            "--lanes",
            "2",
            "--steps",
            "5",
            "--repeats",
            "1",
            "--devices",
            "1",
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    rows = json.loads(out.read_text())["rows"]
    assert len(rows) == 1 and rows[0]["batch"] == 4 and rows[0]["env_steps_per_s"] > 0


@pytest.mark.parametrize("flag, value", [("--lanes", "1"), ("--batches", "0"), ("--devices", "0")])
def test_bench_bad_counts_exit_2_naming_the_flag(tmp_path, capsys, flag, value):
    before = listing(tmp_path)
    rc = main(["bench", flag, value, "--steps", "5", "--json", str(tmp_path / "b.json")])
    assert_rejected(rc, capsys.readouterr().err, flag, tmp_path, before)


def test_default_xla_flags_add_what_the_user_did_not_set(monkeypatch):
    import importlib

    cli_env = importlib.import_module("jaxquad.cli.env")
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_prefer_vector_width=256")
    cli_env.default_xla_flags()
    flags = os.environ["XLA_FLAGS"].split()
    assert "--xla_cpu_prefer_vector_width=256" in flags  # the user's value stays
    assert not any(f.startswith("--xla_cpu_prefer_vector_width=512") for f in flags)
    assert "--xla_backend_optimization_level=2" in flags
    monkeypatch.setenv("XLA_FLAGS", "--xla_backend_optimization_level=3")
    cli_env.default_xla_flags()
    assert os.environ["XLA_FLAGS"].split() == [
        "--xla_backend_optimization_level=3",
        "--xla_cpu_prefer_vector_width=512",
    ]
