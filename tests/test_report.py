"""``jaxquad report``: bad input exits 2 with nothing written (a corpus of flags and
configs) and, on a tiny report (8 seeds x 1 s, one compiled program per controller): the HTML
parses, embeds its PNGs and shows the numbers of ``report.json``; a seed's numbers do not
depend on the chunk size; ``kill -9`` + ``--resume`` gives the same report bit for bit.
Two gain sets of PTCM in one report (``--gains table2 --gains tuned=FILE``): the table2
lanes are the single-set report's bit for bit, the paired differences equal a NumPy
recomputation from the per-seed Parquet files (which hold the CSVs' values), the page
leads with the summary, and a resumed or reproduced run is the same report.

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
import tomllib
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from helpers import cli_env

import jaxquad as jq
from jaxquad.batch import read_csv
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


CMTC_ONLY = gains_toml("cmtc", __import__("jaxquad").cmtc_gains())
#: gain-set flags: {name: (argv with {good} / {cmtc} / {bad} files, expected text)}
BAD_SETS = {
    "--gains label syntax": (["--controller", "ptcm", "--gains", "my set={good}"], "--gains"),
    "--gains duplicate labels": (
        ["--controller", "ptcm", "--gains", "table2", "--gains", "table2"],
        "already names",
    ),
    "--gains duplicate stems": (
        ["--controller", "ptcm", "--gains", "{good}", "--gains", "t={good}", "--gains", "{good}"],
        "label 'good' already",
    ),
    "--gains missing set file": (
        ["--controller", "ptcm", "--gains", "table2", "--gains", "t=nowhere.toml"],
        "--gains 't' file 'nowhere.toml': not found",
    ),
    "--gains file lacking the controller": (
        ["--controller", "ptcm", "--gains", "table2", "--gains", "c={cmtc}"],
        "no [ptcm] table",
    ),
    "--gains sets with --controller both": (
        ["--controller", "both", "--gains", "table2", "--gains", "t={good}"],
        "--controller",
    ),
    "--gains sets without --controller": (["--gains", "table2", "--gains", "t={good}"], "--gains"),
    "--gains table2=FILE": (["--controller", "ptcm", "--gains", "table2={good}"], "'table2'"),
    "--gains LABEL= without a file": (["--controller", "ptcm", "--gains", "t="], "no file"),
    "--gains bad gain in a set": (
        ["--controller", "ptcm", "--gains", "table2", "--gains", "t={bad}"],
        "ptcm.N",
    ),
    "--gains label from a bad path": (
        ["--controller", "ptcm", "--gains", "table2", "--gains", "{spaced}"],
        "LABEL=PATH",
    ),
}
BAD_SET_CONFIGS = {
    "sets bad label": ('controllers = ["ptcm"]\n[[sets]]\nlabel = "a b"', "sets[0].label"),
    "sets repeated label": (
        'controllers = ["ptcm"]\n[[sets]]\nlabel = "a"\n[[sets]]\nlabel = "a"',
        "sets[1].label",
    ),
    "sets with two controllers": ('[[sets]]\nlabel = "a"', "config field 'sets'"),
    "sets missing gains file": (
        'controllers = ["ptcm"]\n[[sets]]\nlabel = "a"\ngains = "nowhere.toml"',
        "sets[0].gains file",
    ),
    "sets other controller's gains": (
        'controllers = ["ptcm"]\n[[sets]]\nlabel = "a"\ncmtc = {alpha = [1, 1, 1, 1, 1, 1]}',
        "sets[0].cmtc",
    ),
    "sets bad inline gain": (
        'controllers = ["ptcm"]\n[[sets]]\nlabel = "a"\nptcm = {lam = [1, 2]}',
        "sets[0]",
    ),
}


BAD_SET_CONFIGS.update({
    "missions bad label": ('[missions."a b"]\nkind = "helix"', "missions.a b"),
    "missions bad kind": ('[missions.m]\nkind = "spiral"', "missions.m.kind"),
    "missions bad period": (
        '[missions.m]\nkind = "lemniscate"\nperiod = -2.0', "missions.m.period"
    ),
})  # fmt: skip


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


@pytest.mark.parametrize("name", list(BAD_SETS))
def test_bad_gain_sets_exit_2_and_write_nothing(name, tmp_path, capsys):
    argv, field = BAD_SETS[name]
    (tmp_path / "good.toml").write_text(GOOD_GAINS)
    (tmp_path / "cmtc.toml").write_text(CMTC_ONLY)
    (tmp_path / "bad.toml").write_text(GOOD_GAINS.replace("N = [", "N = [7.0, "))
    (tmp_path / "my run").mkdir()
    (tmp_path / "my run" / "gains.toml").write_text(GOOD_GAINS)
    files = {k: tmp_path / f"{k}.toml" for k in ("good", "cmtc", "bad")}
    files["spaced"] = tmp_path / "my run" / "gains.toml"
    _bad([a.format(**files) for a in argv], field, tmp_path / "out", capsys)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", list(BAD_SET_CONFIGS))
def test_bad_set_config_exits_2_and_writes_nothing(name, tmp_path, capsys):
    text, field = BAD_SET_CONFIGS[name]
    (tmp_path / "bad.toml").write_text(text + "\n")
    _bad(["--config", tmp_path / "bad.toml"], field, tmp_path / "out", capsys)
    assert not (tmp_path / "out").exists()


def test_gain_set_flags_and_labels(tmp_path):
    """Bare paths are labelled by their stem, a gains.toml by its folder; ``table2`` is the
    base; the resolved config holds every set's full gains inline."""
    from jaxquad.report.config import load_report_config, resolved_text
    from jaxquad.report.sets import entries

    (tmp_path / "tune_a").mkdir()
    a = tmp_path / "tune_a" / "gains.toml"
    a.write_text(gains_toml("ptcm", jq.ptcm_gains()._replace(lam=np.full(6, 7.0))))
    b = tmp_path / "fast.toml"
    b.write_text("[ptcm]\nlam = [9, 9, 9, 9, 9, 9]\n")  # a partial table: over the base
    cfg, base = load_report_config(
        None, {"controllers": ["ptcm"]}, ["table2", str(a), str(b), f"x={b}"]
    )
    assert [s.label for s in cfg.sets] == ["table2", "tune_a", "fast", "x"]
    ents = entries(cfg, base)
    assert [e.config.ptcm.lam for e in ents] == [base.ptcm.lam, [7.0] * 6, [9.0] * 6, [9.0] * 6]
    assert ents[2].config.ptcm.gamma_f == base.ptcm.gamma_f
    text = resolved_text(cfg, base)
    assert text.count("[[sets]]") == 4 and str(b) not in text
    again, base2 = load_report_config(_write(tmp_path / "r.toml", text))
    assert resolved_text(again, base2) == text  # the resolved config reproduces itself
    one, _ = load_report_config(None, {"controllers": ["ptcm"]}, str(a))  # one bare path: base
    assert not one.sets and "[[sets]]" not in resolved_text(*load_report_config(None, None))


def _write(path, text):
    path.write_text(text)
    return path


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
        ["ecdf_position.png", "ecdf_0-1.png", "ecdf_0.5-1.png", "paired_position.png",
         "envelope_position.png", "envelope_attitude.png", "worst_ptcm.png", "worst_cmtc.png"]
    )  # fmt: skip
    assert len(page.imgs) == len(pngs)
    embedded = {base64.b64decode(src.split(",", 1)[1]) for src in page.imgs}
    assert all(src.startswith("data:image/png;base64,") for src in page.imgs)
    assert embedded == {(out / p).read_bytes() for p in pngs}
    assert all(b.startswith(b"\x89PNG\r\n\x1a\n") for b in embedded)
    text = " ".join(page.text)
    for sec in ("sets", "compare", "gains", "seeds", "scenario"):
        for path, v in _numbers(rep[sec], sec):
            assert html.fmt(v) in text, (path, v)
    for k in ("jax", "numpy", "python", "jaxquad", "device"):
        assert str(rep["software"][k]) in text, k
    assert list(rep["sets"]) == ["ptcm", "cmtc"] and rep["dtype"] == "float32"
    assert list(rep["compare"]) == ["cmtc"] and rep["compare"]["cmtc"]["baseline"] == "ptcm"
    s = rep["sets"]["ptcm"]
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
    a, b = _stable(out)["sets"]["ptcm"], _stable(ptcm8)["sets"]["ptcm"]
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
        assert len(_stable(killed)["sets"][c]["worst"]) == 2
    pngs = sorted(f.name for f in ref.glob("*.png"))
    assert pngs == sorted(f.name for f in killed.glob("*.png")) and len(pngs) == 8
    tables = sorted(f.name for f in ref.glob("seeds_*"))
    assert tables == sorted(f.name for f in killed.glob("seeds_*")) and len(tables) == 4
    for name in pngs + tables:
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


# --- gain sets side by side ----------------------------------------------------------------

SETS8 = PTCM8.replace("worst = 0", "worst = 2")


@pytest.fixture(scope="module")
def sets8(tmp_path_factory):
    """PTCM, Table 2 and a "tuned" set (lambda x 1.3), one chunk of 8 seeds x 2 sets (16
    lanes), the 2 worst seeds of each re-run (4 lanes)."""
    root = tmp_path_factory.mktemp("sets8")
    (root / "sets8.toml").write_text(SETS8)
    g = jq.ptcm_gains()
    (root / "tuned.toml").write_text(gains_toml("ptcm", g._replace(lam=np.asarray(g.lam) * 1.3)))
    argv = ["--config", root / "sets8.toml", "--gains", "table2", "--gains"]
    argv.append(f"tuned={root / 'tuned.toml'}")
    _ok(_report(*argv, "--out", root / "out"))
    return root, argv


def test_gain_sets_share_the_seeds_and_the_single_set_numbers(sets8, ptcm8):
    """The table2 lanes of the 2-set program are the single-set report's bit for bit (one
    chunk of 8 seeds both): same seeds, same per-seed numbers, same summaries."""
    out = sets8[0] / "out"
    za, zb = (
        np.load(out / "chunks" / "chunk_00000.npz"),
        np.load(ptcm8 / "chunks" / "chunk_00000.npz"),
    )
    assert list(za["sets"]) == ["table2", "tuned"] and za["m_rmse"].shape[0] == 2
    for k in ("m_rmse", "m_ms", "m_max_abs", "m_chattering", "m_effort", "m_diverged", "e"):
        np.testing.assert_array_equal(za[k][0], zb[k], err_msg=k)
        assert not np.array_equal(za[k][1], zb[k]) or k == "m_diverged", k
    a, b = _stable(out)["sets"]["table2"], _stable(ptcm8)["sets"]["ptcm"]
    assert a["windows"] == b["windows"] and a["divergence"] == b["divergence"]


def _inv_cdf(v, q):
    s = np.sort(v)
    return s[max(1, int(np.ceil(q * s.size - 1e-9))) - 1]


def test_paired_differences_equal_numpy_from_the_parquet(sets8):
    """report.json's paired differences against a brute-force recomputation from the
    per-seed Parquet files: the seeds healthy in both, the statistics' differences, their
    percentile intervals over the explicit resamples (``default_rng(report.rng_seed)``),
    the win rate; the Parquet files hold the CSVs' values and load_results the same."""
    out = sets8[0] / "out"
    rep = json.loads((out / "report.json").read_text())
    t = {k: pq.read_table(out / f"seeds_{k}.parquet") for k in ("table2", "tuned")}
    for k, table in t.items():  # the Parquet file holds the CSV's values (float32 run)
        csv = read_csv(out / f"seeds_{k}.csv")
        assert table.column_names == list(csv)
        for c in csv:
            got = table.column(c).to_numpy()
            if csv[c].dtype.kind == "f":
                assert got.dtype == np.float64, c
                np.testing.assert_array_equal(got.astype(np.float32), csv[c].astype(np.float32), c)
            else:
                np.testing.assert_array_equal(got.astype(csv[c].dtype), csv[c], err_msg=c)
    loaded = jq.load_results(out)
    assert list(loaded) == ["table2", "tuned"] and loaded.kind == "report"
    assert all(loaded[k].equals(t[k]) for k in t)
    a, b = ({c: t[k].column(c).to_numpy() for c in t[k].column_names} for k in t)
    np.testing.assert_array_equal(a["seed"], np.arange(8))
    np.testing.assert_array_equal(a["seed"], b["seed"])
    ok = ~a["diverged"] & ~b["diverged"]
    B, level = 200, 0.95
    cmp = rep["compare"]["tuned"]
    assert cmp["n_common"] == ok.sum() and cmp["divergence"]["neither"] == ok.sum()
    for col in ("rmse_pos@0.5-1", "chattering_u2@0.5-1", "rmse_x@0-1", "effort_u1@0-1"):
        x, y = a[col][ok], b[col][ok]
        got = cmp["windows"][col.split("@")[1]][col]
        n = x.size
        assert got["diff"]["mean"] == pytest.approx(y.mean() - x.mean(), rel=1e-12, abs=1e-15)
        assert got["diff"]["p95"] == _inv_cdf(y, 0.95) - _inv_cdf(x, 0.95)
        assert got["diff"]["worst"] == y.max() - x.max()
        win = (np.sum(y < x) + 0.5 * np.sum(y == x)) / n
        assert got["win"]["rate"] == pytest.approx(win)
        boots = {"mean": [], "median": [], "p99": [], "win": []}
        for row in np.random.default_rng(0).integers(0, n, size=(B, n)):
            boots["mean"].append(y[row].mean() - x[row].mean())
            boots["median"].append(_inv_cdf(y[row], 0.5) - _inv_cdf(x[row], 0.5))
            boots["p99"].append(_inv_cdf(y[row], 0.99) - _inv_cdf(x[row], 0.99))
            boots["win"].append(
                np.mean(np.where(y[row] < x[row], 1, np.where(y[row] == x[row], 0.5, 0)))
            )
        q = [(1 - level) / 2, (1 + level) / 2]
        for k in ("mean", "median", "p99"):
            np.testing.assert_allclose(
                got["ci"][k], np.quantile(boots[k], q), rtol=1e-9, err_msg=col
            )
        np.testing.assert_allclose(got["win"]["ci"], np.quantile(boots["win"], q), rtol=1e-12)
        # the sets' own summaries: the same per-seed values
        assert rep["sets"]["tuned"]["windows"][col.split("@")[1]][col]["mean"] == pytest.approx(
            b[col][~b["diverged"]].mean(), rel=1e-12
        )


class _Outline(HTMLParser):
    """The page's headings, images and <details> blocks, in document order."""

    def __init__(self):
        super().__init__()
        self.events, self.depth, self.tag = [], 0, None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "details":
            self.depth += 1
        if tag in ("h2", "img", "table"):
            self.events.append((tag, a.get("alt"), self.depth))
        self.tag = tag

    def handle_endtag(self, tag):
        if tag == "details":
            self.depth -= 1

    def handle_data(self, data):
        if self.tag == "h2" and data.strip():
            self.events.append(("h2-text", data.strip(), self.depth))
            self.tag = None


def test_gain_set_page_leads_with_the_summary(sets8):
    """Summary first (its table, then the ECDF of the position RMS), then the figures, then
    every full table inside <details>; self-contained; every number of report.json's sets,
    comparisons and gains on the page."""
    out = sets8[0] / "out"
    rep = json.loads((out / "report.json").read_text())
    text_html = (out / "report.html").read_text()
    outline = _Outline()
    outline.feed(text_html)
    heads = [e[1] for e in outline.events if e[0] == "h2-text"]
    assert heads == ["Summary", "Figures", "Tables"]
    ev = [e for e in outline.events if e[0] != "h2-text"]
    assert ev[1] == ("table", None, 0) and ev[2] == ("img", "ecdf_position", 0)  # summary
    after = ev[ev.index(("h2", None, 0), 3) :]  # from the "Tables" heading on
    tables_part = [e for e in after if e[0] == "table"]
    assert tables_part and all(d >= 1 for _, _, d in tables_part)  # all folded
    assert text_html.count("<details>") == 4 + len(rep["scenario"]["windows"])
    page = _Page()
    page.feed(text_html)
    assert not page.external, page.external
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == sorted(
        ["ecdf_position.png", "ecdf_0-1.png", "ecdf_0.5-1.png", "paired_position.png",
         "envelope_position.png", "envelope_attitude.png", "worst_table2.png", "worst_tuned.png"]
    )  # fmt: skip
    embedded = {base64.b64decode(src.split(",", 1)[1]) for src in page.imgs}
    assert embedded == {(out / p).read_bytes() for p in pngs}
    text = " ".join(page.text)
    for sec in ("sets", "compare", "gains"):
        for path, v in _numbers(rep[sec], sec):
            assert html.fmt(v) in text, (path, v)
    assert list(rep["sets"]) == ["table2", "tuned"] and rep["headline"]["window"] == "0.5-1"
    assert rep["gains"]["tuned"]["lam"] == pytest.approx(np.asarray(jq.ptcm_gains().lam) * 1.3)
    assert (out / "config.toml").read_text().count("[[sets]]") == 2


def test_gain_set_resume_and_reproduce_are_bit_identical(sets8, tmp_path):
    """A copy with its chunk and outputs gone (but config.toml): ``--resume`` reruns the
    chunk and writes the same files; ``--config DIR/config.toml`` (the sets inline)
    reproduces the report."""
    import shutil

    root, argv = sets8
    ref = root / "out"
    resumed = tmp_path / "resumed"
    resumed.mkdir()
    shutil.copy(ref / "config.toml", resumed / "config.toml")
    _ok(_report(*argv, "--out", resumed, "--resume"))
    assert _stable(resumed) == _stable(ref)
    files = sorted(f.name for f in ref.iterdir() if f.suffix in (".png", ".csv", ".parquet"))
    assert len(files) == 8 + 4
    for name in [*files, "chunks/chunk_00000.npz"]:
        assert (resumed / name).read_bytes() == (ref / name).read_bytes(), name
    again = tmp_path / "again"
    _ok(_report("--config", ref / "config.toml", "--out", again))
    assert (again / "config.toml").read_text() == (ref / "config.toml").read_text()
    assert _stable(again) == _stable(ref)


LEM = {"kind": "lemniscate", "period": 10.0, "z0": 1.0, "psi": 0.1, "yaw_rate": 0.1}
_LEM_TOML = "".join(f"{k} = {v!r}\n".replace("'", '"') for k, v in LEM.items())
MISSIONS8 = PTCM8 + '[missions.helix]\nkind = "helix"\n[missions.lem]\n' + _LEM_TOML


def test_missions_fly_the_same_seeds_on_each_reference(ptcm8, tmp_path):
    """``[missions.<label>]``: each mission's chunk is bit for bit the chunk of a
    single-mission report whose base flies that reference (``helix``: the base's own, the
    ``ptcm8`` report; ``lem``: a report with ``[base.reference]`` the lemniscate), its
    summary that report's, and the page has a section per mission with its ECDF."""
    (tmp_path / "m.toml").write_text(MISSIONS8)
    (tmp_path / "lem.toml").write_text(PTCM8 + "[base.reference]\n" + _LEM_TOML)
    out, lem_out = tmp_path / "out", tmp_path / "lem"
    _ok(_report("--config", tmp_path / "m.toml", "--out", out))
    _ok(_report("--config", tmp_path / "lem.toml", "--out", lem_out))
    rep = _stable(out)
    assert set(rep["missions"]) == {"helix", "lem"}
    assert rep["missions"]["lem"]["reference"] == LEM
    for label, single in (("helix", ptcm8), ("lem", lem_out)):
        a = np.load(out / "missions" / label / "chunks" / "chunk_00000.npz")
        b = np.load(single / "chunks" / "chunk_00000.npz")
        for k in ("m_rmse", "m_ms", "m_chattering", "m_diverged", "e"):
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{label} {k}")
        want = {k: v for k, v in _stable(single)["sets"]["ptcm"].items()
                if k not in ("worst", "envelope_seeds")}  # fmt: skip
        assert rep["missions"][label]["sets"]["ptcm"] == want, label
    assert rep["missions"]["lem"]["sets"] != rep["missions"]["helix"]["sets"]
    html = (out / "report.html").read_text()
    assert html.index("<h2>Missions</h2>") < html.index("<h2>Figures</h2>")
    assert "Mission lem" in html and (out / "mission_lem.png").stat().st_size > 0
    run = json.loads((out / "report.json").read_text())["run"]
    assert run["chunks_run"] == 3 and run["chunks_skipped"] == 0


def test_a_gains_file_flies_with_its_design(ptcm8, tmp_path):
    """A tuner gains.toml records the design its gains were tuned with (``[design]``):
    the set ``d60`` (Table 2's gains, the command filter at 60 rad/s) beside ``table2``
    flies each set with its own design (per-lane designs in one program), so its lanes
    equal a single-set report whose base is that file (the design shared), and the table2
    lanes the plain report's; the filter changes the numbers."""
    cfg = tmp_path / "ptcm8.toml"
    cfg.write_text(PTCM8)
    gains = tmp_path / "d60.toml"
    gains.write_text(gains_toml("ptcm", jq.ptcm_gains(), "", {"filter_omega": 60.0}))
    _ok(_report("--config", cfg, "--gains", "table2", "--gains", gains, "--out", tmp_path / "s"))
    _ok(_report("--config", cfg, "--gains", gains, "--out", tmp_path / "one"))
    zs = np.load(tmp_path / "s" / "chunks" / "chunk_00000.npz")
    z1 = np.load(tmp_path / "one" / "chunks" / "chunk_00000.npz")
    z0 = np.load(ptcm8 / "chunks" / "chunk_00000.npz")
    assert list(zs["sets"]) == ["table2", "d60"]
    # float32; the per-lane and the shared design are two programs (measured: 3.3e-5 of a
    # chattering index, the sum of |du| over the run; 7.5e-7 of the largest tracking error)
    for k, rtol, atol in (("m_rmse", 2e-5, 0), ("m_chattering", 1e-4, 0), ("e", 0, 2e-6)):
        atol *= np.abs(z0[k]).max()
        np.testing.assert_allclose(zs[k][1], z1[k], rtol=rtol, atol=atol + 1e-12, err_msg=k)
        np.testing.assert_allclose(zs[k][0], z0[k], rtol=rtol, atol=atol + 1e-12, err_msg=k)
        assert np.abs(z1[k] - z0[k]).max() > 1e-3 * np.abs(z0[k]).max(), k
    resolved = tomllib.loads((tmp_path / "s" / "config.toml").read_text())
    assert "design" not in resolved["sets"][0]
    assert resolved["sets"][1]["design"]["filter_omega"] == 60.0
    one = tomllib.loads((tmp_path / "one" / "config.toml").read_text())
    assert one["base"]["design"]["filter_omega"] == 60.0
    # the report says so: report.json's per-set design, and one line on the page
    rep = json.loads((tmp_path / "s" / "report.json").read_text())
    assert rep["design"]["table2"]["filter_omega"] == jq.Config().design.filter_omega == 40.0
    assert rep["design"]["d60"]["filter_omega"] == 60.0
    assert {
        k for k in rep["design"]["d60"] if rep["design"]["d60"][k] != rep["design"]["table2"][k]
    } == {"filter_omega"}
    page = (tmp_path / "s" / "report.html").read_text()
    assert "The sets fly different designs" in page
    assert "<code>filter_omega</code> table2 40, d60 60" in page
    single = (tmp_path / "one" / "report.html").read_text()
    assert "The sets fly different designs" not in single
