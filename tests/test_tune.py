"""``jaxquad tune``: the smoke run through the CLI, bit-identical ``--resume`` after ``kill
-9``, bad configs; the objective, the risk measures and the augmented Lagrangian by hand;
the strategies on closed-form constrained problems; the driver's pick on a synthetic
problem; the test summary recomputed from the per-seed file; the closed-loop gradient of
the Lagrangian against central differences.

The runs, in-process and subprocess, share the suite's persistent JAX compilation cache
(``JAXQUAD_TEST_JAX_CACHE``, conftest.py).
"""

import csv
import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import cli_env

import jaxquad as jq
from jaxquad.cli import main
from jaxquad.tune import load_tune_config, objective, parse_tune_config, strategies
from jaxquad.tune.config import PROBLEM_DESIGN
from jaxquad.tune.heldout import SEED_COLUMNS
from jaxquad.tune.study import (
    failures,
    pick_rounds,
    run_study,
    screen,
    screen_draws,
    train_draws,
    update_hard,
    validation_draws,
    walked,
)

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "sweeps" / "tune_smoke.toml"
TUNE_EXAMPLES = sorted((ROOT / "sweeps").glob("tune_*.toml"))


def _tune(*args, env=None, **kw):
    cmd = [sys.executable, "-m", "jaxquad.cli", "tune", *map(str, args), "--quiet"]
    return subprocess.Popen(cmd, env=env or cli_env(), cwd=ROOT, **kw)


def _toml(v):
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, dict):
        key = lambda k: k if k.replace("_", "").replace("-", "").isalnum() else json.dumps(k)  # noqa: E731
        return "{" + ", ".join(f"{key(k)} = {_toml(x)}" for k, x in v.items()) + "}"
    return repr(v)


def _variant(tmp_path, name, **changes) -> Path:
    """The smoke config with sections merged (``train={"seeds": 0}``) or keys replaced."""
    data = tomllib.loads(SMOKE.read_text())
    for sec, vals in changes.items():
        merge = isinstance(vals, dict) and sec not in ("variables", "bounds", "family")
        data[sec] = {**data.get(sec, {}), **vals} if merge else vals
    lines = [f"{k} = {_toml(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines += [f"[{k}]", *(f"{kk} = {_toml(vv)}" for kk, vv in v.items())]
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def _no_nan(c):
    raise AssertionError(f"not strict JSON: {c}")


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """``(out, stdout)`` of ``jaxquad tune sweeps/tune_smoke.toml``, uninterrupted."""
    out = tmp_path_factory.mktemp("tune") / "smoke"
    p = _tune(SMOKE, "--out", out, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stdout, stderr = p.communicate(timeout=600)
    assert p.returncode == 0, stderr
    return out, stdout


def test_smoke_run_through_the_cli(smoke_run):
    out, stdout = smoke_run
    for f in (
        "gains.toml", "history.csv", "validation.csv", "timings.csv", "study.json",
        "progress.png", "heldout.json", "heldout_seeds.csv", "heldout.png",
    ):  # fmt: skip
        assert (out / f).stat().st_size > 0, f
    assert "tracking_improvement" in stdout and "stressed x1.2" in stdout
    assert "start-up 0.05-0.2 s (reported, not constrained)" in stdout
    cfg = jq.load_config(out / "gains.toml")  # a fragment simulate accepts
    assert cfg.ptcm.gamma_f == [5, 6, 8, 6, 2, 2]  # not tuned: Table 2
    hist = list(csv.DictReader(open(out / "history.csv")))
    assert [int(r["generation"]) for r in hist] == list(range(8))
    val = list(csv.DictReader(open(out / "validation.csv")))
    assert [int(r["generation"]) for r in val] == [2, 2, 4, 4, 6, 6, 8, 8]
    for r in val:  # a set is feasible exactly when no limit fails, and says which one does
        assert (r["feasible"] == "1") == (r["fails"] == ""), r
    h = json.loads((out / "heldout.json").read_text(), parse_constant=_no_nan)
    assert set(h["stressed"]) == {"x1.2", "x1.5"}
    for sec in (h, *h["stressed"].values()):
        assert set(sec["diverged"]) == {"tuned", "table2"}
        assert len(sec["tracking_improvement_ci"]) == 2
        assert set(sec["chattering_ratio_per_seed"]) == {"u1", "u2", "u3", "u4"}
    study = json.loads((out / "study.json").read_text())
    assert study["generations"] == 8 and study["resumed_from"] is None
    assert main(["tune", str(SMOKE), "--out", str(out)]) == 2  # non-empty --out


def test_parquet_tables_hold_the_csv_values(smoke_run):
    """history / validation / heldout_seeds as Parquet beside their CSVs, through
    ``jq.load_results``: same columns in the same order, integers int64 and exact, the 0/1
    flags bool (history's ``feasible`` and validation's ``diverged`` are counts), labels
    text, every other number the CSV's float64 value exactly (the CSV writes shortest
    round-trip reprs)."""
    import pyarrow as pa

    out, _ = smoke_run
    flags = {"validation": ("feasible", "picked"), "heldout_seeds": ("diverged",)}
    res = jq.load_results(out)
    assert res.kind == "tune" and list(res) == ["history", "validation", "heldout_seeds"]
    for name, t in res.items():
        rows = list(csv.DictReader(open(out / f"{name}.csv")))
        assert t.column_names == list(rows[0]) and t.num_rows == len(rows), name
        for c in t.column_names:
            col, text = t.column(c), [r[c] for r in rows]
            if c in flags.get(name, ()):
                assert col.type == pa.bool_() and col.to_pylist() == [v == "1" for v in text]
            elif c in ("set", "source", "fails", "screen_fails"):
                assert col.type == pa.string() and col.to_pylist() == text, (name, c)
            elif pa.types.is_integer(col.type):
                assert col.to_pylist() == [int(v) for v in text], (name, c)
            else:
                assert col.type == pa.float64(), (name, c)
                np.testing.assert_array_equal(col.to_numpy(), np.array(text, float), (name, c))


def test_resume_after_kill_is_bit_identical(smoke_run, tmp_path):
    """Killed (``kill -9``) after its checkpoint of generation 4 or 6, then ``--resume``: the
    same files as the uninterrupted run, bit for bit, and the resumed run started at the
    checkpoint's generation (the generations before it were not run again)."""
    ref, _ = smoke_run
    out = tmp_path / "killed"
    p = _tune(SMOKE, "--out", out, env=cli_env(JAXQUAD_TUNE_PAUSE="0.3"))
    ckpt = out / "checkpoint.pkl"
    deadline = time.monotonic() + 600
    gen = 0
    while time.monotonic() < deadline and p.poll() is None:
        if ckpt.exists():
            try:
                gen = pickle.loads(ckpt.read_bytes())["gen"]
            except (OSError, EOFError, pickle.UnpicklingError):
                gen = 0
            if gen >= 4:
                break
        time.sleep(0.02)
    assert p.poll() is None, "the run ended before it could be killed"
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    killed_at = pickle.loads(ckpt.read_bytes())["gen"]
    assert killed_at in (4, 6)
    assert not (out / "gains.toml").exists()
    assert _tune(SMOKE, "--out", out, "--resume").wait(timeout=600) == 0
    for f in (
        "gains.toml", "history.csv", "validation.csv", "heldout.json", "heldout_seeds.csv",
        "history.parquet", "validation.parquet", "heldout_seeds.parquet",
    ):  # fmt: skip
        assert (out / f).read_bytes() == (ref / f).read_bytes(), f
    study = json.loads((out / "study.json").read_text())
    assert study["resumed_from"] == killed_at
    assert study["generations_run"] == 8 - killed_at  # what was skipped


def test_resume_refuses_another_configuration(smoke_run, tmp_path, capsys):
    """``--resume`` on a tuning directory of another configuration: exit 2, one line naming
    the directory's config.toml, and nothing in DIR changes; another ``--budget`` is the
    same tuning (a resumed run may be given more time)."""
    ref, _ = smoke_run
    out = tmp_path / "copy"
    shutil.copytree(ref, out)
    before = {f.name: f.read_bytes() for f in out.iterdir() if f.is_file()}
    other = _variant(tmp_path, "other.toml", seed=1)
    assert main(["tune", str(other), "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "config.toml" in err[0] and "different tuning" in err[0], err
    assert {f.name: f.read_bytes() for f in out.iterdir() if f.is_file()} == before
    text = (out / "config.toml").read_text()
    assert "budget" not in text and tomllib.loads(text)["seed"] == 0


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"controller": "pid"}, "controller"),
        ({"method": "newton"}, "method"),
        ({"budget": "ten minutes"}, "budget"),
        ({"budget": "0g"}, "budget"),
        ({"budget": "2.5g"}, "budget"),
        ({"dtype": "float16"}, "dtype"),
        ({"variables": {"kappa": "all"}}, "variables.kappa"),
        ({"variables": {"lam": ["q"]}}, "variables.lam"),
        ({"variables": {"lam": []}}, "variables.lam"),
        ({"variables": {"lam": ["z", "z"]}}, "variables.lam"),
        ({"variables": {}}, "variables"),
        ({"bounds": {"gamma_f": [1.0, 2.0]}}, "bounds.gamma_f"),
        ({"bounds": {"lam": [5.0, 1.0]}}, "bounds.lam"),
        ({"box": [2.0, 4.0]}, "box"),
        ({"family": {"gust_amp": [0.6, 0.2]}}, "family"),
        ({"family": {"warp": 1.0}}, "family"),
        ({"objective": {"risk": "max"}}, "objective.risk"),
        ({"objective": {"alpha": 1.0}}, "objective.alpha"),
        ({"objective": {"tolerance": -0.1}}, "objective.tolerance"),
        ({"objective": {"max_seed_ratio": 0.5}}, "objective.max_seed_ratio"),
        ({"objective": {"constrained": ["u5"]}}, "objective.constrained[0]"),
        ({"objective": {"constrained": ["u2", "u2"]}}, "objective.constrained"),
        ({"train": {"seeds": 0}}, "train.seeds"),
        ({"train": {"window": [0.3, 0.2]}}, "train.window"),
        ({"train": {"window": [0.1, 9.0]}}, "train.window"),
        ({"train": {"dt": 0.5}}, "train.dt"),
        ({"train": {"scales": []}}, "train.scales"),
        ({"train": {"scales": [1.0, 2.0]}}, "train.scales"),  # m(t) <= 0
        ({"validation": {"scale": 1.7}}, "validation.scale"),  # m(t) <= 0
        ({"validation": {"every": 0}}, "validation.every"),
        ({"validation": {"screen_confidence": 1.0}}, "validation.screen_confidence"),
        ({"validation": {"seed_start": 1001}}, "validation.seed_start"),
        ({"heldout": {"seed_start": 100001}}, "heldout.seed_start"),
        ({"heldout": {"scales": [2.0]}}, "heldout.scales"),
        ({"heldout": {"ci": 1.5}}, "heldout.ci"),
        ({"heldout": {"startup": [0.2, 0.1]}}, "heldout.startup"),
        ({"heldout": {"startup": [0.1, 9.0]}}, "heldout.startup"),
        ({"heldout": {"startup": [0.1]}}, "heldout.startup"),
        ({"objective": {"startup_ratio": 1.5}, "method": "gradient"}, "objective.startup_ratio"),
        ({"objective": {"startup_ratio": 0}}, "objective.startup_ratio"),
        ({"objective": {"startup_ratio": 1.5}}, "objective.startup_ratio"),  # smoke window 0.2 s
        ({"heldout": {"seed_start": 2**31 - 2}}, "heldout.seed_start"),
        ({"cmaes": {"popsize": 2}}, "cmaes.popsize"),
        ({"cmaes": {"sigma": 0}}, "cmaes.sigma"),
        ({"random": {"box": [2.0, 3.0]}}, "random.box"),
        ({"gradient": {"optimizer": "lbfgs"}}, "gradient.optimizer"),
        ({"hybrid": {"switch": 1.0}}, "hybrid.switch"),
        ({"hybrid": {"length": 1.5}}, "hybrid.length"),
        ({"hybrid": {"mode": "blend"}}, "hybrid.mode"),
        ({"unknown": 1}, "unknown"),
    ],
)
def test_bad_config_exits_2_naming_the_field(tmp_path, capsys, changes, field):
    cfg = _variant(tmp_path, "bad.toml", **changes)
    out = tmp_path / "out"
    assert main(["tune", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("jaxquad: error: "), err
    assert f"'{field}'" in err[0], err[0]
    assert not out.exists()


def test_bad_flags_exit_2(tmp_path, capsys):
    assert main(["tune", "--out", str(tmp_path / "o"), "--budget", "5 parsecs"]) == 2
    assert "'budget'" in capsys.readouterr().err
    assert main(["tune", "--out", str(tmp_path / "o"), "--method", "newton"]) == 2
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("path", TUNE_EXAMPLES, ids=lambda p: p.name)
def test_example_tune_configs_parse(path):
    load_tune_config(path)


def test_the_default_problem():
    cfg = parse_tune_config({})
    assert (cfg.controller, cfg.method, cfg.budget) == ("ptcm", "cmaes", "80g")
    assert cfg.cmaes.popsize == 32
    # the recipe that spells the default out is the default, field for field
    spelled = load_tune_config(ROOT / "sweeps" / "tune_lambda_gamma.toml")
    assert spelled.model_dump() == load_tune_config(None).model_dump()
    assert list(cfg.variables) == ["lam", "gamma_f", "gamma_eta", "gamma_alpha", "gamma_mu"]
    assert parse_tune_config({"controller": "cmtc"}).variables == {
        f: "all" for f in ("lam", "gamma_f", "alpha", "beta")
    }


def test_splits_are_disjoint_for_every_generation():
    cfg = parse_tune_config({})
    from jaxquad.tune.study import _seed_cap

    cap = _seed_cap(cfg)
    train = np.concatenate(
        [np.r_[d[0][0], d[1][0]] for d in map(lambda g: train_draws(cfg, g), (0, cap - 1))]
    )
    assert train.max() < cfg.validation.seed_start and train.min() == cfg.train.seed_start
    vs = validation_draws(cfg)[0]
    test = cfg.heldout.seed_start + np.arange(cfg.heldout.seeds)
    assert vs.max() < test.min()
    (seeds, scales), (lseeds, lscales) = train_draws(cfg, 3)
    # 16 short, 4 long and 2 replay slots per generation
    assert list(seeds[:3]) == [1066, 1067, 1068] and list(scales[:4]) == [1.0, 1.2, 1.0, 1.2]
    assert list(lseeds) == [1082, 1083, 1084, 1085, 1086, 1087] and set(lscales) == {1.2}
    # the replay slots take the hardest earlier draws, as many as there are
    _, (lseeds, _) = train_draws(cfg, 3, {1017: 5, 1040: 2, 1003: 1})
    assert list(lseeds) == [1082, 1083, 1084, 1085, 1017, 1040]
    _, (lseeds, _) = train_draws(cfg, 3, {1017: 5})
    assert list(lseeds) == [1082, 1083, 1084, 1085, 1017, 1087]
    # the screen: the first 64 of its 512 seeds nominal, all 512 x 1.2
    seeds, scales, nominal, stressed = screen_draws(cfg)
    s0 = cfg.validation.seed_start + cfg.validation.seeds
    assert np.array_equal(seeds, np.r_[np.arange(s0, s0 + 64), np.arange(s0, s0 + 512)])
    assert np.array_equal(scales, np.r_[np.ones(64), np.full(512, 1.2)])
    assert nominal.sum() == 64 and np.array_equal(stressed, ~nominal)


# --- the objective by hand --------------------------------------------------------------


def test_risk_measures_against_brute_force():
    rng = np.random.default_rng(0)
    e = rng.exponential(size=(3, 20))
    for alpha in (0.5, 0.8, 0.9, 0.97):
        k = int(np.ceil((1 - alpha) * 20 - 1e-9))
        brute = [np.mean(sorted(row)[-k:]) for row in e]
        np.testing.assert_allclose(objective.risk(e, "cvar", alpha), brute, rtol=1e-14)
        np.testing.assert_allclose(objective.risk(jnp.asarray(e), "cvar", alpha), brute, rtol=1e-12)
        s = np.sort(e, 1)
        pos = alpha * 19
        lo = int(np.floor(pos))
        q = s[:, lo] + (pos - lo) * (s[:, min(lo + 1, 19)] - s[:, lo])
        np.testing.assert_allclose(objective.risk(e, "quantile", alpha), q, rtol=1e-14)
    np.testing.assert_allclose(objective.risk(e, "mean", 0.9), e.sum(1) / 20, rtol=1e-14)


def _metrics(ms_pos, ch, dv):
    """Metrics leaves (P, S, 1, ...) with the position mean square split over z, x, y."""
    ms_pos, ch = np.asarray(ms_pos, float), np.asarray(ch, float)
    ms = np.zeros((*ms_pos.shape, 1, 6))
    ms[..., 0, 0], ms[..., 0, 4], ms[..., 0, 5] = 0.5 * ms_pos, 0.25 * ms_pos, 0.25 * ms_pos
    ms[..., 0, 1] = 99.0  # attitude: not in the objective
    return {"ms": ms, "chattering": ch[..., None, :], "diverged": np.asarray(dv, bool)}


def test_the_start_up_limit_by_hand():
    """``objective.startup_ratio``: the seed-mean chattering over the start-up window (the
    metrics' second) of each constrained input against the base's, on the nominal draws;
    the violation adds log(ratio / limit) where it is above; failures() names it."""
    cfg = parse_tune_config({"objective": {"startup_ratio": 1.5}})
    ch = np.ones((3, 3, 2, 4))  # (P, S, window, input)
    ch[1, :2, 1, 2] = [2.0, 1.6]  # u3 start-up seed mean 1.8 > 1.5 (nominal draws)
    ch[1, 2, 1, 1] = 9.0  # u2 on the stressed draw: not in the seed mean
    ch[2, :2, 1, 0] = 9.0  # u1: not constrained
    ms = np.zeros((3, 3, 2, 6))
    ms[:, :, :, 0] = 1.0
    m = {"ms": ms, "chattering": ch, "diverged": np.zeros((3, 3), bool)}
    base = {"ms": ms[0], "chattering": np.ones((3, 2, 4)), "diverged": np.zeros(3, bool)}
    nominal, stressed = np.array([1, 1, 0], bool), np.array([0, 0, 1], bool)
    a = objective.assess(m, base, nominal, stressed, cfg.objective)
    np.testing.assert_allclose(a.startup[1], [1.0, 1.0, 1.8, 1.0], rtol=1e-14)
    np.testing.assert_allclose(a.violation, [0.0, np.log(1.8 / 1.5), 0.0], rtol=1e-12)
    assert list(a.feasible) == [True, False, True]
    assert failures(cfg, a, 1) == "u3 start-up ratio 1.8 > 1.5" and failures(cfg, a, 0) == ""
    off = objective.assess(m, base, nominal, stressed, parse_tune_config({}).objective)
    assert off.startup is None and list(off.feasible) == [True, True, True]


def test_assess_by_hand():
    obj = parse_tune_config({"objective": {"tolerance": 0.1, "max_seed_ratio": 3.0}}).objective
    # 3 draws: 0, 1 nominal, 2 stressed; base chattering 1 on every input and draw
    base = _metrics([1.0, 1.0, 1.0], np.ones((3, 4)), [0, 0, 0])
    base = {k: v for k, v in base.items()}
    base = {
        k: v for k, v in zip(base, (base["ms"], base["chattering"], base["diverged"]), strict=True)
    }
    ch = np.ones((4, 3, 4))
    ch[1, :2, 2] = [1.1, 1.2]  # u3 seed-mean 1.15 > 1.1 on the nominal draws
    ch[2, 2, 1] = 3.5  # u2 on the stressed draw: 3.5 > 3 (its seed mean is nominal only: 1)
    ch[3, :, 0] = 50.0  # u1: not constrained
    m = _metrics(
        [[1, 2, 3], [1, 1, 1], [2, 2, 2], [4, 4, 4]], ch, [[0] * 3, [0] * 3, [0] * 3, [0, 1, 0]]
    )
    base = {k: v[0] for k, v in _metrics([[1, 1, 1]], np.ones((1, 3, 4)), [[0, 0, 0]]).items()}
    nominal, stressed = np.array([1, 1, 0], bool), np.array([0, 0, 1], bool)
    a = objective.assess(m, base, nominal, stressed, obj)
    np.testing.assert_allclose(a.f, np.log([2.0, 1.0, 2.0, 4.0]), rtol=1e-14)
    np.testing.assert_allclose(a.ratio[1], [1.0, 1.0, 1.15, 1.0], rtol=1e-14)
    np.testing.assert_allclose(a.worst[2], [1.0, 3.5, 1.0, 1.0], rtol=1e-14)
    np.testing.assert_allclose(a.worst[3], [50.0, 1.0, 1.0, 1.0])  # u1 is not constrained
    np.testing.assert_allclose(
        a.violation, [0, np.log(1.15 / 1.1), np.log(3.5 / 3.0), 1.0], rtol=1e-12
    )
    assert list(a.feasible) == [True, False, False, False]
    np.testing.assert_allclose(a.rms, np.sqrt([1.5, 1.0, 2.0, 4.0]), rtol=1e-14)
    # feasibility first: the feasible set, then the infeasible ones by violation
    assert list(np.argsort(objective.rank_key(a))) == [0, 1, 2, 3]


def test_draw_failures_by_hand():
    obj = parse_tune_config({"objective": {"constrained": ["u2", "u3"]}}).objective
    # 3 sets x 4 draws; base chattering 1, except draw 3 where the base diverges
    ch = np.ones((3, 4, 4))
    ch[0, 0, 1] = 3.01  # u2 above 3 x the base: fails draw 0
    ch[1, 0, 1] = 2.99  # within: passes
    ch[1, 1, 3] = 9.0  # u4: not constrained
    ch[2, 3, 2] = 9.0  # u3 on draw 3, where the base diverged: not counted
    dv = np.zeros((3, 4))
    dv[2, 2] = dv[0, 2] = 1  # two sets diverge on draw 2
    m = _metrics(np.ones((3, 4)), ch, dv)
    base = {k: v[0] for k, v in _metrics([[1] * 4], np.ones((1, 4, 4)), [[0, 0, 0, 1]]).items()}
    assert list(objective.draw_failures(m, base, obj)) == [1, 0, 2, 0]


def test_hard_draws_stay_in_the_pool_while_a_set_fails_them():
    pool = update_hard({}, np.array([10, 11, 12, 13]), np.array([0, 2, 5, 2]))
    assert list(pool.items()) == [(12, 5), (11, 2), (13, 2)]  # hardest first, ties by seed
    # 12 replayed and passed by every set: it leaves; 11 not run again: kept as it was
    pool = update_hard(pool, np.array([20, 21, 12, 13]), np.array([0, 1, 0, 4]))
    assert list(pool.items()) == [(13, 4), (11, 2), (21, 1)]


def test_lagrangian_by_hand_and_its_gradient_by_central_differences():
    jax.config.update("jax_enable_x64", True)
    obj = parse_tune_config({"objective": {"tolerance": 0.05}}).objective
    rng = np.random.default_rng(1)
    S = 6
    ch0 = jnp.asarray(rng.uniform(0.5, 1.5, (S, 1, 4)))
    nominal = np.array([1, 0] * 3, bool)
    lam, mu = jnp.asarray([0.0, 2.0, 0.1, 0.0]), 10.0

    def metrics(x):  # x (3,): position error scale and two chattering multipliers
        ms = jnp.zeros((S, 1, 6)).at[:, 0, 0].set(x[0] ** 2 * jnp.arange(1.0, S + 1))
        ch = (
            ch0
            * jnp.asarray([1.0, 1.0, 1.0, 1.0])
            * jnp.stack([jnp.ones(()), x[1], x[2], jnp.ones(())])
        )
        return {"ms": ms, "chattering": ch, "divergence_penalty": jnp.zeros((S, 1))}

    def L(x):
        return objective.lagrangian(metrics(x), {"chattering": ch0}, nominal, obj, lam, mu)[0]

    x = jnp.asarray([0.3, 1.2, 0.9])
    g = np.log([1.0, 1.2, 0.9, 1.0]) - np.log(1.05)
    g[[0]] = 0  # u1 is not constrained
    psi = np.where(g >= -lam / mu, lam * g + mu * g**2 / 2, -(lam**2) / (2 * mu))
    psi[0] = 0.0
    f = np.log(np.mean(0.09 * np.arange(1, S + 1)))
    np.testing.assert_allclose(L(x), f + psi.sum(), rtol=1e-12)
    grad = jax.grad(L)(x)
    h = 1e-6
    fd = [(L(x + h * e) - L(x - h * e)) / (2 * h) for e in np.eye(3)]
    np.testing.assert_allclose(grad, fd, rtol=1e-7)


# --- strategies on closed-form problems --------------------------------------------------


def _quadratic_tell(thetas, target, limit):
    """A constrained problem: f = |theta - target|^2, feasible where theta_0 <= limit."""
    f = np.log(np.sum((thetas - target) ** 2, 1) + 1e-12)
    viol = np.maximum(thetas[:, 0] - limit, 0.0)
    z = np.zeros((len(thetas), 4))
    return strategies.Told(objective.Assessment(f, z, z, np.zeros(len(thetas)), viol, f))


def test_cmaes_finds_the_constrained_optimum_of_a_quadratic():
    theta0, target = np.zeros(4), np.array([1.0, -0.5, 0.25, 0.0])
    s = strategies.CMAES(theta0, theta0 - 3, theta0 + 3, popsize=12, sigma=0.5, seed=3)
    state = s.init()
    for _ in range(150):
        ask = s.ask(state, 0.0)
        state = s.tell(state, ask, _quadratic_tell(ask.thetas, target, 0.5))
    np.testing.assert_allclose(s.favourite(state), [0.5, -0.5, 0.25, 0.0], atol=2e-3)
    # the state pickles and continues bit for bit (what --resume relies on)
    copy = pickle.loads(pickle.dumps(state))
    a1, a2 = s.ask(state, 0.0), s.ask(copy, 0.0)
    np.testing.assert_array_equal(a1.thetas, a2.thetas)


def test_separable_cmaes_learns_the_scales_of_an_ill_conditioned_problem_faster():
    """Why ``cmaes.diagonal`` is the default: in 30-D, within the ~40-100 generations a
    tuning budget holds, full CMA-ES barely adapts its covariance (c_mu ~ 0.006) while the
    separable variant learns per-coordinate scales ~10x faster. On a separable quadratic
    with curvatures 1..1000, after 60 generations of 16 the diagonal run's mean is ~7x
    closer in f (measured: 21.7 against 151.6); pycma's default is the full one."""
    n, w = 30, 10.0 ** np.linspace(0, 3, 30)
    f = {}
    for diagonal in (False, True):
        s = strategies.CMAES(np.ones(n), np.full(n, -9.0), np.full(n, 9.0), 16, 0.5, 0, diagonal)
        state = s.init()
        for _ in range(60):
            ask = s.ask(state, 0.0)
            ff = np.log(np.sum(w * ask.thetas**2, 1))
            z = np.zeros((16, 4))
            told = strategies.Told(objective.Assessment(ff, z, z, np.zeros(16), np.zeros(16), ff))
            state = s.tell(state, ask, told)
        f[diagonal] = np.sum(w * s.favourite(state) ** 2)
    assert f[True] < f[False] / 4, f
    assert type(state["es"].sm).__name__ != "GaussFullSampler"  # pycma took the option


def test_gradient_strategy_dual_ascent_reaches_the_kkt_point():
    """min (x0 - 2)^2 + (x1 + 1)^2 s.t. g = x0 - 1 <= 0: x* = (1, -1), multiplier 2."""
    lo, hi = np.full(2, -5.0), np.full(2, 5.0)
    s = strategies.Gradient(np.zeros(2), lo, hi, "adam", 0.05, 10.0, 5.0, 0.5)
    state = s.init()
    for _ in range(1500):
        ask = s.ask(state, 0.0)
        x, lam, mu = ask.thetas[0], ask.lam[1], ask.mu
        g = x[0] - 1.0
        dpsi = lam + mu * g if g >= -lam / mu else 0.0
        grad = np.array([2 * (x[0] - 2) + dpsi, 2 * (x[1] + 1)])
        told = strategies.Told(None, 0.0, np.array([0.0, g, 0.0, 0.0]), grad)
        state = s.tell(state, ask, told)
    np.testing.assert_allclose(s.favourite(state), [1.0, -1.0], atol=2e-2)
    np.testing.assert_allclose(state["lam"][1], 2.0, atol=5e-2)


def test_random_search_is_sobol_in_the_box_and_resumable():
    theta0 = np.log([2.0, 3.0])
    s = strategies.RandomSearch(theta0, theta0 - 9, theta0 + 9, 8, [0.25, 4.0], seed=0)
    st = s.init()
    a = s.ask(st, 0.0)
    assert np.all(np.abs(a.thetas - theta0) <= np.log(4.0) + 1e-12)
    st = s.tell(st, a, _quadratic_tell(a.thetas, theta0, 99.0))
    b = s.ask(st, 0.0)
    from scipy.stats import qmc

    u = qmc.Sobol(2, scramble=True, seed=0).random(16)[8:]
    np.testing.assert_allclose(b.thetas, theta0 + np.log(0.25) + u * np.log(16.0), rtol=1e-13)


def test_hybrid_switches_at_its_share_of_the_budget():
    theta0 = np.zeros(3)
    cma = strategies.CMAES(theta0, theta0 - 2, theta0 + 2, 6, 0.3, 0)
    grad = strategies.Gradient(theta0, theta0 - 2, theta0 + 2, "sgd", 0.1, 1.0, 1.0, 0.1)
    h = strategies.Hybrid(cma, grad, 0.5)
    st = h.init()
    a = h.ask(st, 0.2)
    assert len(a.thetas) == 6 and not a.grad
    st = h.tell(st, a, _quadratic_tell(a.thetas, theta0 + 1, 9.0))
    fav = h.favourite(st)
    b = h.ask(st, 0.5)
    assert b.grad and np.array_equal(b.thetas[0], fav)  # the gradient starts at CMA's mean


def _ill_conditioned_run(make, gens=60, seed=0):
    """f = sum w_i x_i^2 with curvatures 1..1000 in 30-D (the separable test's problem),
    the exact gradient of log f wherever a strategy asks for one."""
    n, w = 30, 10.0 ** np.linspace(0, 3, 30)
    cma = strategies.CMAES(np.ones(n), np.full(n, -9.0), np.full(n, 9.0), 16, 0.5, seed, True)
    s = make(cma)
    state, asked = s.init(), []
    for _ in range(gens):
        ask = s.ask(state, 0.0)
        asked.append(ask)
        ff = np.log(np.sum(w * ask.thetas**2, 1))
        z = np.zeros((16, 4))
        told = strategies.Told(objective.Assessment(ff, z, z, np.zeros(16), np.zeros(16), ff))
        if ask.grad:
            gr = 2 * w * ask.at / np.sum(w * ask.at**2)
            told = told._replace(loss=0.0, g=np.zeros(4), grad=gr)
        state = s.tell(state, ask, told)
    return s, state, asked, w


def _injected(length=0.5):
    n = 30
    grad = strategies.Gradient(
        np.ones(n), np.full(n, -9.0), np.full(n, 9.0), "adam", 0.03, 1.0, 10.0, 1.0
    )
    return lambda cma: strategies.Injected(cma, grad, 2, length)


def test_injected_point_is_the_natural_gradient_step_of_the_asked_length():
    """After a generation with a gradient, the next population's first set is CMA-ES's
    mean plus -C grad scaled to 0.5 sqrt(n) in C's Mahalanobis norm, C = sigma^2
    diag(variances sigma_vec^2) (separable CMA-ES keeps its diagonal in sigma_vec):
    checked by hand from pycma's sigma and variances, against the exact gradient of the
    problem at the mean the gradient was asked at."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # pycma warns of an injected point it was not told
        s, state, asked, w = _ill_conditioned_run(_injected(0.5), gens=4)
        es = state["cmaes"]["es"]
        at = asked[-1].at
        mean = np.asarray(es.mean) + 1.0  # theta0 = 1
        nxt = s.ask(state, 0.0)
    assert [a.grad for a in asked] == [False, False, True, True]
    gr = 2 * w * at / np.sum(w * at**2)
    c = es.sigma**2 * np.asarray(es.sm.variances) * np.asarray(es.sigma_vec.scaling) ** 2
    d = nxt.thetas[0] - mean
    np.testing.assert_allclose(d / np.linalg.norm(d), -c * gr / np.linalg.norm(c * gr), atol=1e-9)
    np.testing.assert_allclose(np.sqrt(np.sum(d**2 / c)), 0.5 * np.sqrt(30), rtol=1e-6)
    assert state["injected"] == 2


def test_gradient_injection_speeds_cmaes_up_on_an_ill_conditioned_problem():
    """Why ``hybrid.mode = "inject"``: with one natural-gradient candidate in each
    population of 16, the 30-D quadratic of curvatures 1..1000 is ~2x lower after 60
    generations than plain separable CMA-ES on the same seeds (measured: mean 10.2 against
    ~20); a gradient of the wrong sign makes it worse than CMA-ES."""
    f = {}
    for name, make in [("cmaes", lambda c: c), ("inject", _injected(0.5))]:
        vals = []
        for seed in range(4):
            s, state, _, w = _ill_conditioned_run(make, seed=seed)
            vals.append(np.sum(w * s.favourite(state) ** 2))
        f[name] = np.mean(vals)
    assert f["inject"] < f["cmaes"] / 1.5, f
    # its state pickles and continues bit for bit (what --resume relies on)
    s, state, _, _ = _ill_conditioned_run(_injected(0.5), gens=5)
    copy = pickle.loads(pickle.dumps(state))
    np.testing.assert_array_equal(s.ask(state, 0.0).thetas, s.ask(copy, 0.0).thetas)


# --- the driver on a synthetic problem ---------------------------------------------------


class _FakeProblem:
    """forward(): position ms = |theta - c|^2 + 1e-3 per draw; u2 chattering ratio to the
    base = exp(theta_0) (feasible on validation iff theta_0 <= log(1.02))."""

    def __init__(self, n=3):
        self.theta0 = np.zeros(n)
        self.space = SimpleNamespace(log_lo=np.full(n, -2.0), log_hi=np.full(n, 2.0))
        self.c = np.array([0.5, -0.3, 0.2])[:n]
        self.calls = []

    def chunk(self, n):
        return n

    def forward(self, thetas, seeds, scales, section="train", chunk=None):
        P, S = len(thetas), len(seeds)
        self.calls.append((section, P, S))
        ms = np.sum((thetas - self.c) ** 2, 1)[:, None] + 1e-3 + 0 * seeds[None]
        ch = np.ones((P, S, 4))
        ch[:, :, 1] = np.exp(thetas[:, 0])[:, None]
        m = _metrics(ms, ch, np.zeros((P, S)))
        b = {
            k: v[0]
            for k, v in _metrics(np.ones((1, S)), np.ones((1, S, 4)), np.zeros((1, S))).items()
        }
        return m, b


class _FragileProblem(_FakeProblem):
    """:class:`_FakeProblem` whose long training draws with a seed divisible by 5 diverge
    for the sets with theta_1 > -0.2 (the optimum has theta_1 = -0.3); no set chatters more
    than the base on the others."""

    def __init__(self):
        super().__init__()
        self.long = []  # (thetas, seeds) of every long training call

    def forward(self, thetas, seeds, scales, section="train", chunk=None):
        m, b = super().forward(thetas, seeds, scales, section, chunk)
        if section == "validation" and seeds.max() < 100_000:  # a generation's long draws
            self.long.append(seeds.copy())
            m["diverged"] = (seeds[None] % 5 == 0) & (thetas[:, 1:2] > -0.2)
            m["chattering"] = np.ones_like(m["chattering"])
        return m, b


def test_hard_draws_are_replayed_until_no_set_fails_them_and_survive_resume(tmp_path):
    cfg = parse_tune_config(
        {"budget": "10g", "validation": {"every": 2}, "cmaes": {"popsize": 6}, "seed": 3}
    )
    fake = _FragileProblem()
    res = run_study(cfg, fake)
    replayed = [{x for x in s[4:] if x < s[0]} for s in fake.long]  # earlier generations'
    assert sum(map(len, replayed)) >= 3  # hard draws came back
    assert all(s % 5 == 0 for r in replayed for s in r)  # only hard ones
    for g, r in enumerate(replayed):  # each from an earlier generation's long draws
        assert all(any(s in set(x) for x in fake.long[:g]) for s in r)
    assert [h["replayed"] for h in res.history] == [len(r) for r in replayed]
    # killed after generation 6 (its checkpoint), resumed: the same generations follow
    cfg6 = cfg.model_copy(update={"budget": "6g"})
    run_study(cfg6, _FragileProblem(), out=tmp_path)
    ck = pickle.loads((tmp_path / "checkpoint.pkl").read_bytes())
    assert ck["gen"] == 6 and ck["hard"]  # the pool is in the checkpoint
    again = _FragileProblem()
    res2 = run_study(cfg, again, out=tmp_path, resume=True)
    assert res2.resumed_from == 6 and len(again.long) == 4  # generations 6..9 only
    assert [list(s) for s in again.long] == [list(s) for s in fake.long[6:]]
    for a, b in zip(res.history, res2.history, strict=True):
        assert np.array_equal(a["theta"], b["theta"]) and a["replayed"] == b["replayed"]


def test_the_pick_is_the_best_set_feasible_on_validation():
    cfg = parse_tune_config(
        {
            "budget": "12g",
            "validation": {"every": 3},
            "cmaes": {"popsize": 6},
            "heldout": {"seeds": 0},
        }
    )
    fake = _FakeProblem()
    res = run_study(cfg, fake)
    assert res.generations == 12 and res.stopped == "generations"
    assert [v["generation"] for v in res.validated] == [3, 3, 6, 6, 9, 9, 12, 12]
    feas = [i for i, v in enumerate(res.validated) if v["ratio_u2"] <= 1.02]
    assert [v["feasible"] for v in res.validated] == [i in feas for i in range(8)]
    best = min(feas, key=lambda i: res.validated[i]["f"])
    assert res.picked == best and np.array_equal(res.theta, res.validated[best]["theta"])
    # validation draws: 16 seeds twice (nominal, x 1.2); the 8 sets wait and go in one call
    # (block: 4 rounds x 1 worker x 96 lanes; 8 sets and the base are 288); training: 16
    # draws over 20 s and 4 + 2 (replay) over the validation horizon; the screen: the best
    # set at 4 walk fractions x 64 nominal and 512 x 1.2 draws
    val_calls = [c for c in fake.calls if c[0] == "validation" and c[2] == 32]
    assert val_calls == [("validation", 8, 32)] and ("train", 6, 16) in fake.calls
    assert ("validation", 6, 6) in fake.calls and ("validation", 4, 576) in fake.calls


def test_waiting_sets_survive_a_kill_and_are_validated_once(tmp_path):
    """Sets wait for a block (:data:`~jaxquad.tune.study.BLOCK_ROUNDS`): a run killed with
    sets waiting resumes with them, validates each once, and ends with the same records as
    an uninterrupted run, validated in the same blocks."""
    cfg = parse_tune_config({"budget": "12g", "cmaes": {"popsize": 6}, "heldout": {"seeds": 0}})
    ref = _FakeProblem()
    res = run_study(cfg, ref)

    def blocks(fake):  # sets per validation call (the validation draws: 32)
        return [c[1] for c in fake.calls if c[0] == "validation" and c[2] == 32]

    # 1 worker x 96 lanes x 4 rounds: 10 sets and the base fit, 12 do not; the first
    # generation's pair is validated alone (nothing timed yet), the last generation's too
    assert blocks(ref) == [2, 10, 10, 2]

    class Killed(Exception):
        pass

    def kill(gen, total, info):  # after generation 5's checkpoint
        if gen == 5:
            raise Killed

    with pytest.raises(Killed):
        run_study(cfg, _FakeProblem(), out=tmp_path, progress=kill)
    ck = pickle.loads((tmp_path / "checkpoint.pkl").read_bytes())
    assert ck["gen"] == 5 and [v["generation"] for v in ck["validated"]] == [1, 1]
    assert [w[0] for w in ck["waiting"]] == [2, 2, 3, 3, 4, 4, 5, 5]
    again = _FakeProblem()
    res2 = run_study(cfg, again, out=tmp_path, resume=True)
    assert res2.resumed_from == 5 and blocks(again) == [10, 10, 2]  # no set validated twice
    assert sum(c[:2] == ("train", 6) for c in again.calls) == 7  # generations 5..11 only
    assert len(res2.validated) == len(res.validated) == 24 and res2.picked == res.picked
    for a, b in zip(res.validated, res2.validated, strict=True):
        assert a.keys() == b.keys() and np.array_equal(a.pop("theta"), b.pop("theta"))
        assert a == b


class _ScreenProblem(_FakeProblem):
    """:class:`_FakeProblem` whose u2 chatters 3 % more on the screen's nominal draws (seeds
    1 000 016+ at scale 1) than on the validation seeds: a set that meets the seed-mean
    limit on validation with less than 1 % to spare fails it on the screen."""

    def forward(self, thetas, seeds, scales, section="train", chunk=None):
        m, b = super().forward(thetas, seeds, scales, section, chunk)
        on_screen = (seeds >= 1_000_016) & (np.asarray(scales) == 1.0)
        m["chattering"] = m["chattering"].copy()
        m["chattering"][:, on_screen, :, 1] *= 1.03
        return m, b


def test_the_screen_rechecks_the_seed_mean_limit_on_fresh_seeds():
    """The winner's curse of picking the best of many sets on 16 validation seeds: the
    screen re-checks every constraint on its own seeds, so the validation favourites whose
    u2 ratio is above 1.02 / 1.03 fail there, and the pick is the best set that is not."""
    cfg = parse_tune_config({"budget": "12g", "cmaes": {"popsize": 6}, "heldout": {"seeds": 0}})
    res = run_study(cfg, _ScreenProblem())
    val = res.validated
    order = sorted((i for i, v in enumerate(val) if v["feasible"]), key=lambda i: val[i]["f"])
    assert res.picked >= 0 and res.picked != order[0]
    for i in order[: order.index(res.picked)]:  # screened before the pick: all failed it
        sc = val[i].get("screen")
        if sc is not None:  # (a set validated twice is screened once)
            assert not sc["passed"] and "u2 seed-mean ratio" in sc["fails"]
            assert sc["ratio"][1] == pytest.approx(1.03 * val[i]["ratio_u2"], rel=1e-12)
            assert 1.03 * val[i]["ratio_u2"] > 1.02
    sc = val[res.picked]["screen"]
    assert sc["passed"] and sc["fails"] == "" and sc["diverged"] == 0
    assert sc["ratio"][1] == pytest.approx(1.03 * val[res.picked]["ratio_u2"], rel=1e-12)
    assert sc["ratio"][1] <= 1.02
    # without the screen, or with no nominal screen draw, the pick is the validation favourite
    for v in ({"screen_seeds": 0}, {"screen_nominal": 0}):
        bare = parse_tune_config(
            {"budget": "12g", "cmaes": {"popsize": 6}, "heldout": {"seeds": 0}, "validation": v}
        )
        res = run_study(bare, _ScreenProblem())
        assert res.picked == order[0], v
        if v.get("screen_nominal") == 0:
            sc = res.validated[res.picked]["screen"]
            assert sc["passed"] and sc["fails"] == "" and np.isnan(sc["ratio"][1])


class _ReachProblem(_FakeProblem):
    """:class:`_FakeProblem` whose stressed screen draws (seeds 1 000 016+ at x 1.2)
    diverge for the sets farther than ``R`` from the base gains (theta0 = 0)."""

    R = 0.25

    def forward(self, thetas, seeds, scales, section="train", chunk=None):
        m, b = super().forward(thetas, seeds, scales, section, chunk)
        on = (seeds >= 1_000_016) & (np.asarray(scales) == 1.2)
        far = np.linalg.norm(thetas, axis=1) > self.R
        m["diverged"] = m["diverged"] | (far[:, None] & on[None])
        return m, b


def test_the_screen_walks_the_candidates_back_toward_the_base_gains():
    """``screen_walk``: the best validated set is screened at t = 1, 0.8, .., 0.2 of the
    way from the base gains; the pick is ``t theta`` (theta0 = 0) for the largest t with
    ``t |theta| <= R`` (closed form), and every larger t failed on divergence. Without the
    walk the same problem picks the best feasible set within R."""
    walk = [1.0, 0.8, 0.6, 0.4, 0.2]
    base = {"budget": "12g", "cmaes": {"popsize": 6}, "heldout": {"seeds": 0}}
    res = run_study(
        parse_tune_config({**base, "validation": {"screen_walk": walk}}), _ReachProblem()
    )
    val = res.validated
    order = sorted((i for i, v in enumerate(val) if v["feasible"]), key=lambda i: val[i]["f"])
    best = val[order[0]]["theta"]
    r = np.linalg.norm(best)
    assert r > _ReachProblem.R  # (the problem makes the walk bind)
    t = max(x for x in walk if x * r <= _ReachProblem.R)
    assert res.picked == order[0] and res.walk == t
    assert np.array_equal(res.theta, t * best)
    entries = val[order[0]]["screen_walk"]
    assert [e["t"] for e in entries] == [x for x in walk if x >= t]
    assert all(not e["passed"] and e["fails"].endswith("diverged") for e in entries[:-1])
    assert val[order[0]]["screen"] == entries[-1] and entries[-1]["passed"]
    bare = run_study(parse_tune_config(base), _ReachProblem())
    near = [i for i in order if np.linalg.norm(val[i]["theta"]) <= _ReachProblem.R]
    assert bare.picked == near[0] and bare.walk == 1.0  # the best set within R itself
    assert np.array_equal(bare.theta, val[near[0]]["theta"])


class _ChunkedProblem(_ReachProblem):
    """:class:`_ReachProblem` that counts the rounds of its calls as
    :meth:`Problem.forward` runs them: the lanes (sets + the base) x draws, in calls of
    ``chunk`` lanes, ``workers`` calls side by side; each round sleeps ``round_s``."""

    workers, round_s = 2, 0.0

    def __init__(self, chunk):
        super().__init__()
        self.per, self.rounds = chunk, []

    def forward(self, thetas, seeds, scales, section="train", chunk=None):
        lanes = (len(thetas) + 1) * len(seeds)
        calls = [min(self.per, lanes - k) for k in range(0, lanes, self.per)]
        n = len(calls[:: self.workers])  # rounds, counted call by call
        self.rounds.append(n)
        time.sleep(n * self.round_s)
        return super().forward(thetas, seeds, scales, section, chunk)


def test_the_budget_reserve_counts_the_rounds_the_pick_takes():
    """What a wall-clock budget keeps time for after the last generation (validating the
    waiting sets, a screen call, the test) in rounds of the validation program, against the
    rounds the calls make when counted call by call."""
    cfg = parse_tune_config({"heldout": {"seeds": 24}, "validation": {"screen_seeds": 40}})
    for chunk, workers in ((104, 2), (104, 1), (16, 3)):
        fake = _ChunkedProblem(chunk)
        fake.workers = workers
        vs, vsc, *_ = validation_draws(cfg)
        fake.forward(np.zeros((5, 3)), vs, vsc)  # 5 waiting sets
        sd, sc, *_ = screen_draws(cfg)
        fake.forward(np.zeros((4, 3)), sd, sc)  # one screen call: four sets
        h = cfg.heldout
        n = h.seeds * (1 + len(h.scales))  # every seed at every scale
        fake.forward(np.zeros((1, 3)), np.zeros(n, np.int32), np.ones(n))
        assert pick_rounds(cfg, chunk, workers, sets=5) == tuple(fake.rounds), (chunk, workers)
    assert pick_rounds(cfg, 104, 2)[0] == 0  # nothing waits


def test_a_wall_clock_budget_cuts_the_screen_after_the_calls_it_kept_time_for():
    """Every walked set fails (``R`` = 0: every set but the base diverges on the screen's
    stressed draws); with the deadline passed, the screen makes the ``reserved`` calls the
    budget kept time for and stops, cut, with the base gains; with no deadline it screens
    every candidate; a pass ends it before the deadline matters."""
    cfg = parse_tune_config({"validation": {"screen_candidates": 5, "screen_walk": [1.0, 0.5]}})
    rng = np.random.default_rng(1)
    val = [{"theta": rng.normal(size=3)} for _ in range(6)]
    val = [{"theta": np.r_[-abs(v["theta"][0]), v["theta"][1:]]} for v in val]  # u2 <= base
    fake = _ChunkedProblem(104)
    fake.R = 0.0
    past = time.perf_counter() - 1.0
    assert screen(cfg, fake, [dict(v) for v in val], range(6), 104, past, 2) == (-1, 1.0, True)
    assert len(fake.rounds) == 2  # 2 calls of two sets x two t
    fake.rounds.clear()
    got = [dict(v) for v in val]
    assert screen(cfg, fake, got, range(6), 104) == (-1, 1.0, False)
    assert len(fake.rounds) == 3  # 5 candidates x 2 t, four pairs a call
    assert sum("screen" in v for v in got) == 5
    fake.R = 10.0
    fake.rounds.clear()
    assert screen(cfg, fake, [dict(v) for v in val], range(6), 104, past, 0) == (-1, 1.0, True)
    assert screen(cfg, fake, [dict(v) for v in val], range(6), 104, past, 1) == (0, 1.0, False)
    # through run_study: a 1-s budget keeps >= 8 s for the outputs, so one generation (two
    # validated sets), and the screen, past its deadline, makes the 2 calls kept for it
    # (R = 0: none passes), 8 t a candidate: one candidate of two
    fake = _ChunkedProblem(104)
    fake.R = 0.0
    walk = [1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3]
    raw = {"budget": "1s", "cmaes": {"popsize": 6}, "validation": {"screen_walk": walk}}
    res = run_study(parse_tune_config(raw), fake)
    assert (res.generations, res.stopped, res.picked, res.screen_cut) == (1, "budget", -1, True)
    assert sum(v["feasible"] for v in res.validated) == 2
    assert sum("screen" in v for v in res.validated) == 1


def test_walked_is_the_set_itself_at_t_1():
    rng = np.random.default_rng(0)
    theta0, theta = rng.normal(size=30), rng.normal(size=30)
    assert walked(theta0, theta, 1.0) is not None
    assert np.array_equal(walked(theta0, theta, 1.0), theta)  # bit for bit
    np.testing.assert_allclose(walked(theta0, theta, 0.25), 0.75 * theta0 + 0.25 * theta)


def test_ratio_bound_se_against_the_bootstrap():
    """The delta-method standard error of a paired ratio of means (what the screen's
    seed-mean margin uses) against the standard deviation of 40 000 bootstrap ratios
    (measured: within 1.3 % on these draws)."""
    for seed in range(3):
        rng = np.random.default_rng(seed)
        n = 64
        c0 = rng.gamma(4.0, 0.01, n)
        c = 0.9 * c0 * rng.lognormal(0, 0.3, n) + rng.gamma(2.0, 0.002, n)
        ch, ch0 = np.ones((1, n, 4)), np.ones((n, 4))
        ch[0, :, 2], ch0[:, 2] = c, c0
        m, b = _metrics(np.ones((1, n)), ch, np.zeros((1, n))), {"chattering": ch0[:, None]}
        nom = np.ones(n, bool)
        r, ub = objective.ratio_bound(m, b, nom, 0.0)[0], objective.ratio_bound(m, b, nom, 1.0)[0]
        assert r[2] == pytest.approx(c.mean() / c0.mean(), rel=1e-12)
        i = rng.integers(0, n, (40000, n))
        boot = c[i].mean(1) / c0[i].mean(1)
        assert ub[2] - r[2] == pytest.approx(boot.std(), rel=0.03)
        assert ub[1] == 1.0  # no spread: no margin
    assert np.isnan(objective.ratio_bound(m, b, np.eye(n, dtype=bool)[0], 1.0)).all()


class _NoisyScreenProblem(_FakeProblem):
    """:class:`_FakeProblem` whose u2 chattering on the screen's nominal draws alternates
    between (1 + 0.2) and (1 - 0.2) x its mean: same seed-mean ratio, a standard error of
    ``r 0.2 / sqrt(n - 1)`` over n draws."""

    def forward(self, thetas, seeds, scales, section="train", chunk=None):
        m, b = super().forward(thetas, seeds, scales, section, chunk)
        on = np.flatnonzero((seeds >= 1_000_016) & (np.asarray(scales) == 1.0))
        m["chattering"] = m["chattering"].copy()
        # (advanced indices split by a slice: the draw axis comes first)
        m["chattering"][:, on, :, 1] *= (1 + 0.2 * (-1.0) ** np.arange(len(on)))[:, None, None]
        return m, b


def test_the_screen_rechecks_the_seed_mean_limit_with_a_margin():
    """``screen_confidence = 0.95``, a one-sided bound on the re-checked ratio: with 64
    nominal draws a set passes when r (1 + 1.645 x 0.2 / sqrt(63)) <= 1.02, i.e. r <=
    0.9795 (closed form); with the default 0.5 the bound is r and the validation favourite
    passes."""
    base = {"budget": "12g", "cmaes": {"popsize": 6}, "heldout": {"seeds": 0}}
    conf = {**base, "validation": {"screen_confidence": 0.95}}
    res = run_study(parse_tune_config(conf), _NoisyScreenProblem())
    val = res.validated
    order = sorted((i for i, v in enumerate(val) if v["feasible"]), key=lambda i: val[i]["f"])
    z = 1.6448536269514722
    factor = 1 + z * 0.2 / np.sqrt(63)
    assert res.picked >= 0 and val[res.picked]["ratio_u2"] * factor <= 1.02
    for i in order[: order.index(res.picked) + 1]:
        sc = val[i].get("screen")
        if sc is None:
            continue
        assert sc["ratio"][1] == pytest.approx(val[i]["ratio_u2"], rel=1e-12)
        assert sc["bound"][1] == pytest.approx(val[i]["ratio_u2"] * factor, rel=1e-9)
        if i != res.picked:
            assert not sc["passed"] and "u2 seed-mean bound" in sc["fails"]
    assert any(val[i]["ratio_u2"] * factor > 1.02 for i in order[:1])  # the margin binds
    assert run_study(parse_tune_config(base), _NoisyScreenProblem()).picked == order[0]


def test_no_feasible_set_gives_the_base_gains():
    cfg = parse_tune_config({"budget": "4g", "validation": {"every": 2}, "cmaes": {"popsize": 4}})
    fake = _FakeProblem()
    fake.theta0 = np.full(3, 0.5)  # every set near it chatters more than the base on u2
    fake.space = SimpleNamespace(log_lo=np.full(3, 0.4), log_hi=np.full(3, 2.0))
    res = run_study(cfg, fake)
    assert res.picked == -1 and np.array_equal(res.theta, fake.theta0)
    assert all("u2 seed-mean ratio" in v["fails"] for v in res.validated)


# --- the test summary from its per-seed file ----------------------------------------------


def test_heldout_summary_recomputed_from_the_per_seed_file(smoke_run):
    """tracking_improvement, its paired bootstrap interval, the chattering ratios and the
    divergence counts of heldout.json, recomputed from heldout_seeds.csv alone."""
    out, _ = smoke_run
    h = json.loads((out / "heldout.json").read_text())
    rows = list(csv.DictReader(open(out / "heldout_seeds.csv")))
    assert list(rows[0]) == list(SEED_COLUMNS)
    cfg = tomllib.loads(SMOKE.read_text())
    B = cfg["heldout"]["bootstrap"]
    rng = np.random.default_rng(cfg.get("seed", 0))
    for scale, sec in [(1.0, h), (1.2, h["stressed"]["x1.2"]), (1.5, h["stressed"]["x1.5"])]:
        get = {
            name: [r for r in rows if float(r["scale"]) == scale and r["set"] == name]
            for name in ("tuned", "table2")
        }
        e = {
            n: np.array([sum(float(r[k]) for k in ("ms_z", "ms_x", "ms_y")) for r in v])
            for n, v in get.items()
        }
        n = len(e["tuned"])
        ti = 1 - (sum(e["tuned"]) / sum(e["table2"])) ** 0.5
        assert sec["tracking_improvement"] == pytest.approx(ti, rel=1e-12, abs=1e-14)
        boots = sorted(
            1 - (sum(e["tuned"][i]) / sum(e["table2"][i])) ** 0.5
            for i in rng.integers(0, n, size=(B, n))
        )
        lo, hi = np.quantile(boots, [0.025, 0.975])
        assert sec["tracking_improvement_ci"] == pytest.approx([lo, hi], rel=1e-12)
        # the window's chattering, then the start-up window's from its own columns
        for pre, part in (("", sec), ("startup_", sec["startup"])):
            for j in range(1, 5):
                c = {k: [float(r[f"{pre}chattering_u{j}"]) for r in v] for k, v in get.items()}
                assert part["chattering_ratio"][f"u{j}"] == pytest.approx(
                    sum(c["tuned"]) / sum(c["table2"]), rel=1e-12
                )
                per = sorted(a / b for a, b in zip(c["tuned"], c["table2"], strict=True))
                summary = part["chattering_ratio_per_seed"][f"u{j}"]
                assert summary["max"] == pytest.approx(per[-1])
                assert summary["seeds_above_1"] == sum(p > 1 for p in per)
        for name in ("tuned", "table2"):
            assert sec["diverged"][name] == sum(int(r["diverged"]) for r in get[name])
        assert sec["startup"]["window"] == cfg["heldout"]["startup"]
        for name in ("tuned", "table2"):
            e0 = [sum(float(r[f"startup_ms_{a}"]) for a in "zxy") for r in get[name]]
            rms = sec["startup"]["position_rms"][name]
            assert rms == pytest.approx((sum(e0) / n) ** 0.5, rel=1e-12)


# --- the closed-loop gradient ------------------------------------------------------------


@pytest.fixture(scope="module")
def f64_problem():
    jax.config.update("jax_enable_x64", True)
    from jaxquad.tune import make_problem

    cfg = parse_tune_config(
        {
            "dtype": "float64",
            "variables": {"lam": ["z", "x"], "gamma_mu": ["y"]},
            "train": {"duration": 0.3, "window": [0.1, 0.3], "seeds": 2, "scales": [1.0, 1.2]},
            "gradient": {"remat_block": 0},
        }
    )
    return make_problem(cfg)


def test_closed_loop_lagrangian_gradient_matches_central_differences(f64_problem):
    """Through the program :meth:`Problem.precompile_grad` compiled (the hybrid's)."""
    p = f64_problem
    (seeds, scales), _ = train_draws(p.cfg, 0)
    nominal = scales == 1.0
    p.precompile_grad(seeds, scales)  # the hybrid's path: compiled in the background
    theta = p.theta0 + np.array([0.3, -0.2, 0.1])
    _, base = p.forward(theta[None], seeds, scales)
    lam = np.array([0.0, 0.5, 0.5, 0.5])
    loss, g, grad = p.value_and_grad(theta, seeds, scales, base, nominal, lam, 10.0)
    h = 1e-7  # the chattering index is a total variation: kinks below ~1e-6 (|du| = 0)
    fd = []
    for e in np.eye(3):
        lp = p.value_and_grad(theta + h * e, seeds, scales, base, nominal, lam, 10.0)[0]
        lm = p.value_and_grad(theta - h * e, seeds, scales, base, nominal, lam, 10.0)[0]
        fd.append((lp - lm) / (2 * h))
    np.testing.assert_allclose(grad, fd, rtol=2e-5, atol=1e-9 * np.max(np.abs(fd)))
    # the forward program's metrics of the same set give the same Lagrangian's f
    m, _ = p.forward(theta[None], seeds, scales)
    e = m["ms"][0, :, 0][:, [0, 4, 5]].sum(-1)
    ratio = m["chattering"][0, nominal, 0].mean(0) / base["chattering"][nominal, 0].mean(0)
    gg = np.log(ratio) - np.log(1.02)
    gg[0] = 0.0
    np.testing.assert_allclose(g, gg, rtol=1e-9, atol=1e-12)
    assert np.isfinite(loss) and abs(loss - np.log(e.mean())) < 10.0


def test_the_gradient_checkpoints_blocks_only_past_the_per_step_limit():
    """Per-step checkpoints alone while draws x steps fit ``PER_STEP_LANE_STEPS``, blocks of
    ~sqrt(steps) around them past it; a configured block is kept; the forward has none."""
    from jaxquad.tune import problem as pr

    raw = tomllib.loads(SMOKE.read_text())
    p = pr.make_problem(parse_tune_config(raw))
    n = p.sim("train").n_steps
    fits = pr.PER_STEP_LANE_STEPS // n
    assert n > 4 and fits > 0
    assert p.sim("train", True, fits) == p.sim("train", True, 1)
    assert (p.sim("train", True, fits).remat, p.sim("train", True, fits).remat_block) == (True, 0)
    assert p.sim("train", True, fits + 1).remat_block == int(np.sqrt(n))
    assert p.sim("train", False, fits + 1).remat_block == 0
    raw["gradient"] = {**raw.get("gradient", {}), "remat_block": 3}
    q = pr.make_problem(parse_tune_config(raw))
    assert q.sim("train", True, 1).remat_block == q.sim("train", True, fits + 1).remat_block == 3


def test_tuning_programs_are_a_bounded_lru(monkeypatch):
    """Jitted tuning programs are kept by value (a second request is the same object) in a
    bounded LRU, whose evictions drop their background compiles too."""
    from jaxquad.tune import problem as pr

    p = pr.make_problem(parse_tune_config(tomllib.loads(SMOKE.read_text())))
    monkeypatch.setattr(pr, "PROGRAMS_MAX", 3)
    monkeypatch.setattr(pr, "_PROGRAMS", type(pr._PROGRAMS)())
    monkeypatch.setattr(pr, "_COMPILING", {})
    s = p.sim("train")
    fns = [pr._forward_program(p.controller, p.family.structure, s._replace(dt=dt), p.space)
           for dt in (1e-3, 2e-3, 4e-3)]  # fmt: skip
    pr._COMPILING[id(fns[0])] = "pending"
    assert pr._forward_program(p.controller, p.family.structure, s, p.space) is fns[0]
    pr._forward_program(p.controller, p.family.structure, s._replace(dt=5e-3), p.space)
    assert len(pr._PROGRAMS) == 3 and id(fns[0]) in pr._COMPILING  # fns[1] went, not fns[0]
    pr._forward_program(p.controller, p.family.structure, s._replace(dt=6e-3), p.space)
    pr._forward_program(p.controller, p.family.structure, s._replace(dt=7e-3), p.space)
    assert len(pr._PROGRAMS) == 3 and id(fns[0]) not in pr._COMPILING


# --- missions: the training reference and the test missions ------------------------------

MISSIONS = """
budget = "2g"
[variables]
lam = ["x", "y"]
[reference]  # train on lemniscates, a mission per seed
kind = "lemniscate"
family = true
a = [1.5, 2.5]
b = [1.0, 2.0]
period = [15.0, 30.0]
z0 = 1.0
[train]
duration = 0.3
window = [0.1, 0.3]
seeds = 2
long = 0
replay = 0
[validation]
seeds = 2
seed_start = 100000
duration = 0.3
window = [0.1, 0.3]
every = 2
screen_seeds = 0
[heldout]
seeds = 4
seed_start = 200000
duration = 0.3
window = [0.1, 0.3]
scales = [1.2]
bootstrap = 50
[heldout.missions.helix]  # and test on the paper's helix too
kind = "helix"
[cmaes]
popsize = 4
"""


def test_training_and_test_missions_fly_their_references(tmp_path):
    """The top-level test sections fly the training mission (``[reference]``: lemniscates)
    and ``missions.helix`` the Section 5 helix: Table 2's per-seed numbers of each equal an
    independent ``jq.evaluate`` of the base gains on that mission's scenario (same seeds,
    family and horizon; the command filter at PROBLEM_DESIGN's 60 rad/s), and each
    mission's improvement is recomputed from ``heldout_missions.csv``."""
    from jaxquad.tune import load_tune_config, tune

    path = tmp_path / "missions.toml"
    path.write_text(MISSIONS)
    cfg = load_tune_config(path)
    out = tmp_path / "out"
    res = tune(cfg, out)
    h = json.loads((out / "heldout.json").read_text(), parse_constant=_no_nan)
    assert set(h["missions"]) == {"helix"} and set(h["missions"]["helix"]["stressed"]) == {"x1.2"}
    assert (out / "heldout_helix.png").stat().st_size > 0
    rows = list(csv.DictReader(open(out / "heldout_missions.csv")))
    assert list(rows[0]) == ["mission", *SEED_COLUMNS] and len(rows) == 2 * 2 * 4
    seeds = jnp.arange(200000, 200004)
    sim = jq.SimConfig(dt=1e-3, duration=0.3, windows=((0.1, 0.3),))
    ref = tomllib.loads(MISSIONS)["reference"]
    lem = jq.load_config(None, {"reference": ref, "sim.dtype": "float32"})
    for scenario, table in (
        (lem.scenario(), list(csv.DictReader(open(out / "heldout_seeds.csv")))),
        (jq.make("ptcm")[2], rows),
    ):
        ctrl, params, _ = jq.make("ptcm")
        d = params.design  # the tuning problem's command filter (PROBLEM_DESIGN)
        w = jnp.asarray(PROBLEM_DESIGN["filter_omega"], d.filter_omega.dtype)
        params = params._replace(design=d._replace(filter_omega=w))
        m = jq.evaluate(ctrl, params, scenario, seeds, cfg=sim)
        want = np.asarray(m.ms[0, :, 0][:, [0, 4, 5]], np.float64)
        got = np.array(
            [[float(r[k]) for k in ("ms_z", "ms_x", "ms_y")] for r in table
             if r["set"] == "table2" and float(r["scale"]) == 1.0]
        )  # fmt: skip
        np.testing.assert_allclose(got, want, rtol=2e-6)
    helix = {
        n: [r for r in rows if r["set"] == n and float(r["scale"]) == 1.0]
        for n in ("tuned", "table2")
    }
    e = {n: sum(float(r[k]) for r in v for k in ("ms_z", "ms_x", "ms_y")) for n, v in helix.items()}
    assert h["missions"]["helix"]["tracking_improvement"] == pytest.approx(
        1 - (e["tuned"] / e["table2"]) ** 0.5, rel=1e-12
    )
    assert res.mission_metrics["helix"][1.0][1]["ms"].shape == (4, 1, 6)


@pytest.mark.parametrize(
    "section, field",
    [
        ({"reference": {"kind": "lemniscate", "period": -1.0}}, "reference.period"),
        ({"heldout": {"missions": {"w": {"kind": "waypoints", "family": True, "n_points": 1}}}},
         "heldout.missions.w.n_points"),
        ({"heldout": {"missions": {"a b": {"kind": "helix"}}}}, "heldout.missions.a b"),
        ({"heldout": {"missions": {"h": {"kind": "spiral"}}}}, "heldout.missions.h.kind"),
    ],
)  # fmt: skip
def test_bad_missions_name_the_field(tmp_path, section, field):
    from jaxquad.tune import load_tune_config

    path = tmp_path / "bad.toml"
    path.write_text("\n".join(f"{k} = {_toml(v)}" for k, v in section.items()) + "\n")
    with pytest.raises(jq.ConfigError, match=f"config field '{field}'"):
        load_tune_config(path)


def test_gains_toml_records_the_design_the_gains_were_tuned_with(tmp_path):
    """A base with the command filter at 60 rad/s: ``gains.toml`` carries ``[design]
    filter_omega = 60`` (and nothing else of the design), so ``jaxquad simulate --config``
    flies the gains with it; the default design writes no table."""
    from jaxquad.config import load_config, parse_config
    from jaxquad.config.schema import design_changes
    from jaxquad.tune.outputs import gains_toml

    cfg = parse_config({"design": {"filter_omega": 60.0, "att_scale": [0.5, 0.25]}})
    assert design_changes(cfg) == {"filter_omega": 60.0, "att_scale": [0.5, 0.25]}
    assert design_changes(parse_config({})) == {}
    g = jq.ptcm_gains()._replace(lam=np.full(6, 7.25))
    path = tmp_path / "gains.toml"
    path.write_text(gains_toml("ptcm", g, "tuned", design_changes(cfg)))
    back = load_config(path)
    assert back.design.filter_omega == 60.0 and back.design.att_scale == [0.5, 0.25]
    assert back.design.filter_zeta == parse_config({}).design.filter_zeta
    assert back.ptcm.lam == [7.25] * 6
    assert "[design]" not in gains_toml("ptcm", g, "tuned", design_changes(parse_config({})))


def test_the_problem_flies_the_design_it_records(tmp_path):
    """The default problem flies the command filter at PROBLEM_DESIGN's 60 rad/s; a base
    config's [design] overrides it, and the tune config's [design] both (what gains.toml
    then records: :func:`test_gains_toml_records_the_design_the_gains_were_tuned_with`)."""
    from jaxquad.tune.problem import make_problem

    def omega(cfg):
        return float(make_problem(cfg).params.design.filter_omega)

    assert omega(load_tune_config(None)) == PROBLEM_DESIGN["filter_omega"] == 60.0
    base = tmp_path / "base.toml"
    base.write_text("[design]\nfilter_omega = 50.0\nfilter_zeta = 0.9\n")
    tune = tmp_path / "tune.toml"
    tune.write_text(f'base_config = "{base.name}"\n')
    cfg = load_tune_config(tune)
    assert omega(cfg) == 50.0 and cfg.design == {"filter_omega": 50.0, "filter_zeta": 0.9}
    tune.write_text(f'base_config = "{base.name}"\n[design]\nfilter_omega = 45.0\n')
    p = make_problem(load_tune_config(tune))
    assert float(p.params.design.filter_omega) == 45.0
    assert float(p.params.design.filter_zeta) == pytest.approx(0.9)
