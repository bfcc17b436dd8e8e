"""``jaxquad report``: bad input exits 2 with nothing written (a corpus of flags and
configs) and, on a tiny report (8 seeds x 1 s, one compiled program per controller): the HTML
parses, embeds its PNGs and shows the numbers of ``report.json``; a seed's numbers do not
depend on the chunk size; ``kill -9`` + ``--resume`` gives the same report bit for bit.

Runs are subprocesses as users run them (:func:`helpers.cli_env`: optimised, one host device
per core) sharing the suite's persistent JAX compilation cache (``JAXQUAD_TEST_JAX_CACHE``,
conftest.py): only the first run of this file compiles.
"""

import base64
import json
import os
import signal
import subprocess
import sys
import time
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from helpers import cli_env

from jaxquad.cli import main
from jaxquad.report import html
from jaxquad.tune.outputs import gains_toml

ROOT = Path(__file__).resolve().parents[1]
TINY = """\
controllers = ["ptcm", "cmtc"]
seeds = 8
chunk = 4
[sim]
duration = 1.0
windows = [[0.0, 1.0], [0.5, 1.0]]
[family]
horizon = 1.0
gust_dur = [0.05, 0.2]
[report]
worst = 2
bootstrap = 200
"""


def _report(*args, env=None, **kw):
    cmd = [sys.executable, "-m", "jaxquad.cli", "report", *map(str, args), "--quiet"]
    kw.setdefault("stdout", subprocess.PIPE)
    kw.setdefault("stderr", subprocess.PIPE)
    return subprocess.Popen(cmd, env=env or cli_env(), cwd=ROOT, text=True, **kw)


def _ok(p, timeout=400):
    out, err = p.communicate(timeout=timeout)
    assert p.returncode == 0, (out, err)
    return out


def _stable(path: Path) -> dict:
    """report.json without ``run`` (timings, date, command): what must be bit-identical."""
    d = json.loads((path / "report.json").read_text())
    d.pop("run")
    return d


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    cfg = root / "tiny.toml"
    cfg.write_text(TINY)
    out = root / "ref"
    _ok(_report("--config", cfg, "--out", out))
    return cfg, out


# --- bad input: one line, exit 2, nothing written -----------------------------------------

GOOD_GAINS = gains_toml("ptcm", __import__("jaxquad").ptcm_gains())
BAD_CONFIGS = {
    "malformed TOML": ("seeds = [", "malformed TOML"),
    "unknown key": ("colour = 1", "colour"),
    "unknown section key": ("[sim]\nspeed = 1", "sim.speed"),
    "unknown report key": ("[report]\nfancy = true", "report.fancy"),
    "wrong type": ('seeds = "many"', "seeds"),
    "negative seed count": ("seeds = -4", "seeds"),
    "negative seed count table": ("seeds = {start = 0, count = -1}", "seeds.count"),
    "negative seed start": ("seeds = {start = -1, count = 2}", "seeds.start"),
    "seeds beyond 2**31": ("seeds = {start = 2147483647, count = 2}", "seeds"),
    "unknown controller": ('controllers = ["pid"]', "controllers[0]"),
    "no controller": ("controllers = []", "controllers"),
    "repeated controller": ('controllers = ["ptcm", "ptcm"]', "controllers"),
    "zero chunk": ("chunk = 0", "chunk"),
    "bad dtype": ('[sim]\ndtype = "float16"', "sim.dtype"),
    "bad dt": ("[sim]\ndt = 0.5", "sim.dt"),
    "zero duration": ("[sim]\nduration = 0.0", "sim.duration"),
    "window outside": ("[sim]\nduration = 1.0\nwindows = [[0.5, 2.0]]", "sim.windows"),
    "empty window": ("[sim]\nduration = 1.0\nwindows = [[0.5, 0.5]]", "sim.windows"),
    "unknown family field": ("[family]\nwind = 2.0", "family"),
    "empty family range": ("[family]\ngust_amp = [0.6, 0.2]", "family"),
    "mass variation beyond the mass": ("[family]\ndm_amp = [0.6, 3.0]", "family"),
    "envelope rate not dividing": (
        "[sim]\nduration = 0.95\n[report]\nenvelope_hz = 10",
        "report.envelope_hz",
    ),
    "zero bootstrap": ("[report]\nbootstrap = 0", "report.bootstrap"),
    "ci of 1": ("[report]\nci = 1.0", "report.ci"),
    "too many worst seeds": ("[report]\nworst = 50", "report.worst"),
    "bad base gain": ("[base.ptcm]\nlam = [1, 2, 3]", "ptcm.lam"),
    "missing base config": ('base_config = "nowhere.toml"', "base_config"),
    "simulate config, bad plant": ("[plant]\nm = -1.0", "plant.m"),
    "simulate config, bad sim": ("[sim]\ndt = 0.2\n[plant]\nm = 2.8", "sim.dt"),
}
BAD_FLAGS = {
    "negative --seeds": (["--seeds", "-3"], "--seeds"),
    "zero --seeds": (["--seeds", "0"], "--seeds"),
    "non-integer --seeds": (["--seeds", "many"], "--seeds"),
    "zero --duration": (["--duration", "0"], "--duration"),
    "inf --duration": (["--duration", "inf"], "--duration"),
    "unknown --controller": (["--controller", "pid"], "--controller"),
    "bad --dtype": (["--dtype", "float16"], "--dtype"),
    "zero --chunk": (["--chunk", "0"], "--chunk"),
    "missing --config": (["--config", "nowhere.toml"], "--config"),
    "missing --gains": (["--gains", "nowhere.toml"], "--gains"),
    "--resume with --force": (["--resume", "--force"], "--force"),
}
BAD_GAINS = {
    "gains.toml malformed": ("[ptcm\nlam = 1", "malformed TOML"),
    "gains.toml not gains": ("[sim]\ndt = 0.001", "--gains"),
    "gains.toml empty": ("# nothing\n", "--gains"),
    "gains.toml bad value": (GOOD_GAINS.replace("N = [", "N = [7.0, "), "ptcm.N"),
    "gains.toml unknown gain": ("[ptcm]\nkappa = [1, 1, 1, 1, 1, 1]", "ptcm.kappa"),
}


def _bad(argv, field, out, capsys):
    assert main(["report", *map(str, argv), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("jaxquad: error:"), err
    assert field in err, err


@pytest.mark.parametrize("name", list(BAD_CONFIGS))
def test_bad_config_exits_2_and_writes_nothing(name, tmp_path, capsys):
    text, field = BAD_CONFIGS[name]
    (tmp_path / "bad.toml").write_text(text + "\n")
    _bad(["--config", tmp_path / "bad.toml"], field, tmp_path / "out", capsys)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", list(BAD_FLAGS))
def test_bad_flag_exits_2_and_writes_nothing(name, tmp_path, capsys):
    argv, field = BAD_FLAGS[name]
    _bad(argv, field, tmp_path / "out", capsys)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", list(BAD_GAINS))
def test_bad_gains_file_exits_2_and_writes_nothing(name, tmp_path, capsys):
    text, field = BAD_GAINS[name]
    (tmp_path / "gains.toml").write_text(text)
    _bad(["--gains", tmp_path / "gains.toml"], field, tmp_path / "out", capsys)
    assert not (tmp_path / "out").exists()


def test_nonempty_out_needs_resume_or_force(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    _bad(["--seeds", "4"], "not empty", out, capsys)
    _bad(["--seeds", "4", "--resume"], "no config.toml", out, capsys)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_a_tuner_gains_toml_is_accepted(tmp_path):
    from jaxquad.report.config import load_report_config

    path = tmp_path / "gains.toml"
    path.write_text(
        gains_toml("ptcm", __import__("jaxquad").ptcm_gains()._replace(lam=np.full(6, 7.0)))
    )
    cfg, base = load_report_config(None, {"controllers": ["ptcm"]}, str(path))
    assert base.ptcm.lam == [7.0] * 6 and cfg.controllers == ["ptcm"]


# --- the tiny report -----------------------------------------------------------------------


class _Page(HTMLParser):
    def __init__(self):
        super().__init__()
        self.imgs, self.text, self.stack, self.external = [], [], [], []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.imgs.append(a["src"])
        for k in ("href", "src"):
            if k in a and not a[k].startswith(("data:", "#")):
                self.external.append(a[k])
        if tag == "script":
            self.external.append("<script>")

    def handle_data(self, data):
        self.text.append(data)


def _numbers(d, path=""):
    """(path, value) of every number in the summary part of report.json."""
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _numbers(v, f"{path}.{k}")
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from _numbers(v, f"{path}[{i}]")
    elif isinstance(d, int | float) and not isinstance(d, bool):
        yield path, d


def test_tiny_report_html_embeds_pngs_and_shows_the_json(tiny):
    _, out = tiny
    rep = json.loads((out / "report.json").read_text())
    page = _Page()
    page.feed((out / "report.html").read_text())
    page.close()
    assert not page.external, page.external
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == sorted(
        ["ecdf_0-1.png", "ecdf_0.5-1.png", "envelope_position.png", "envelope_attitude.png",
         "worst_ptcm.png", "worst_cmtc.png"]
    )  # fmt: skip
    assert len(page.imgs) == len(pngs)
    embedded = {base64.b64decode(src.split(",", 1)[1]) for src in page.imgs}
    assert all(src.startswith("data:image/png;base64,") for src in page.imgs)
    assert embedded == {(out / p).read_bytes() for p in pngs}
    assert all(b.startswith(b"\x89PNG\r\n\x1a\n") for b in embedded)
    text = " ".join(page.text)
    for sec in ("controllers", "gains", "seeds", "scenario"):
        for path, v in _numbers(rep[sec], sec):
            assert html.fmt(v) in text, (path, v)
    for k in ("jax", "numpy", "python", "jaxquad", "device"):
        assert str(rep["software"][k]) in text, k
    assert set(rep["controllers"]) == {"ptcm", "cmtc"} and rep["dtype"] == "float32"
    s = rep["controllers"]["ptcm"]
    assert s["divergence"]["n"] == 8 and set(s["windows"]) == {"0-1", "0.5-1"}
    assert s["windows"]["0.5-1"]["rmse_x@0.5-1"]["n"] == 8 - s["divergence"]["diverged"]
    assert len(s["worst"]) == 2


PTCM8 = TINY.replace('["ptcm", "cmtc"]', '["ptcm"]').replace("chunk = 4", "chunk = 8")
PTCM8 = PTCM8.replace("worst = 2", "worst = 0")


@pytest.fixture(scope="module")
def ptcm8(tmp_path_factory):
    """PTCM alone, one chunk of 8 seeds, no worst-seed re-run."""
    root = tmp_path_factory.mktemp("report8")
    (root / "ptcm8.toml").write_text(PTCM8)
    _ok(_report("--config", root / "ptcm8.toml", "--out", root / "out"))
    return root / "out"


def test_seed_numbers_do_not_depend_on_the_chunk_size(tiny, ptcm8):
    _, out = tiny
    a, b = _stable(out)["controllers"]["ptcm"], _stable(ptcm8)["controllers"]["ptcm"]
    assert a["windows"] == b["windows"] and a["divergence"] == b["divergence"]
    za = [np.load(out / "chunks" / f"chunk_0000{i}.npz") for i in (0, 1)]
    zb = np.load(ptcm8 / "chunks" / "chunk_00000.npz")
    for k in ("m_rmse", "m_max_abs", "m_chattering", "m_effort", "m_diverged", "e"):
        np.testing.assert_array_equal(np.concatenate([z[k] for z in za]), zb[k], err_msg=k)


def test_kill_9_then_resume_is_bit_identical(tiny, tmp_path):
    """The tiny report (2 controllers x 2 chunks, 2 worst seeds each re-run) killed after its
    first chunk: ``--resume`` runs only the missing chunks and the worst-seed re-runs, and
    writes the uninterrupted run's report and figures bit for bit."""
    cfg, ref = tiny
    killed = tmp_path / "killed"
    p = _report("--config", cfg, "--out", killed, env=cli_env(JAXQUAD_REPORT_CHUNK_PAUSE="5"))
    first = killed / "chunks" / "chunk_00000.npz"
    deadline = time.monotonic() + 300
    while not first.exists() and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    os.kill(p.pid, signal.SIGKILL)
    p.communicate()
    assert p.returncode == -signal.SIGKILL
    done = sorted((killed / "chunks").glob("*.npz"))
    n = len(list((ref / "chunks").glob("*.npz")))
    assert n == 4 and 1 <= len(done) < n and not (killed / "report.json").exists()
    assert not list(killed.glob("worst_*.png"))  # the worst seeds are re-run after the chunks
    assert main(["report", "--config", str(cfg), "--out", str(killed)]) == 2  # busy DIR
    before = {f.name: (f.stat().st_mtime_ns, f.read_bytes()) for f in done}
    _ok(_report("--config", cfg, "--out", killed, "--resume"))
    # resumed, not restarted: the chunks on disk were not written again, the rest were run
    assert {f.name: (f.stat().st_mtime_ns, f.read_bytes()) for f in done} == before
    run = json.loads((killed / "report.json").read_text())["run"]
    assert (run["chunks_skipped"], run["chunks_run"]) == (len(done), n - len(done))
    # the same report as the uninterrupted run, worst-seed re-runs included
    assert _stable(killed) == _stable(ref)
    for c in ("ptcm", "cmtc"):
        assert len(_stable(killed)["controllers"][c]["worst"]) == 2
    pngs = sorted(f.name for f in ref.glob("*.png"))
    assert pngs == sorted(f.name for f in killed.glob("*.png")) and len(pngs) == 6
    for name in pngs:
        assert (killed / name).read_bytes() == (ref / name).read_bytes(), name
    for f in (ref / "chunks").glob("*.npz"):
        assert (killed / "chunks" / f.name).read_bytes() == f.read_bytes(), f.name


def test_compile_cache_location_follows_the_environment(monkeypatch, tmp_path):
    from jaxquad.cli.env import compile_cache_dir

    for var in ("JAX_COMPILATION_CACHE_DIR", "JAXQUAD_CACHE_DIR", "XDG_CACHE_HOME"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert compile_cache_dir() == tmp_path / ".cache" / "jaxquad" / "xla"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compile_cache_dir() == tmp_path / "xdg" / "jaxquad" / "xla"
    monkeypatch.setenv("JAXQUAD_CACHE_DIR", str(tmp_path / "own"))
    assert compile_cache_dir() == tmp_path / "own"
    monkeypatch.setenv("JAXQUAD_CACHE_DIR", "off")
    assert compile_cache_dir() is None
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "jax"))
    assert compile_cache_dir() == tmp_path / "jax"  # the user's JAX setting wins


def test_a_second_run_loads_its_programs_from_the_cli_cache(tmp_path):
    """With no cache of the user's, the CLI keeps its programs in ``JAXQUAD_CACHE_DIR``: the
    second run of a report compiles nothing new and gives the same report bit for bit. The
    directory already holds an entry without an access-time file (as a process with no
    size limit on the same directory writes them): JAX's eviction would fail on it and lose
    every write, unless the CLI repairs it first (``main.repair_cache``)."""
    cfg = tmp_path / "cmtc.toml"
    cfg.write_text(TINY.replace('["ptcm", "cmtc"]', '["cmtc"]'))
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / "jit_other-0123-cache").write_bytes(b"an entry of another program")
    env = cli_env(JAXQUAD_CACHE_DIR=str(cache))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)  # the suite's (conftest.py)
    _ok(_report("--config", cfg, "--out", tmp_path / "a", env=env))
    entries = sorted(f.name for f in cache.glob("*-cache"))
    assert len(entries) >= 3  # the Monte Carlo and the worst-seed re-run at least, and ours
    assert (cache / "jit_other-0123-atime").read_bytes() == bytes(8)  # the oldest: goes first
    _ok(_report("--config", cfg, "--out", tmp_path / "b", env=env))
    assert sorted(f.name for f in cache.glob("*-cache")) == entries
    assert _stable(tmp_path / "a") == _stable(tmp_path / "b")
