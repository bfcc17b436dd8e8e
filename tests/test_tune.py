"""``jaxquad tune``: the smoke run through the CLI, gradient vs central differences, no NaN
gradient from a diverging start, bit-identical ``--resume`` after ``kill -9``, bad configs.

The runs, in-process and subprocess, share the suite's persistent JAX compilation cache
(``JAXQUAD_TEST_JAX_CACHE``, conftest.py): the closed-loop gradient (~1-2 min on 2
cores) compiles once per run of the suite.
"""

import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import jaxquad as jq
from jaxquad.cli import main
from jaxquad.tune import make_problem, objective, parse_tune_config

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "sweeps" / "tune_smoke.toml"


def _env():
    env = dict(os.environ)  # with the suite's compilation cache (conftest.py)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _tune(*args, **kw):
    cmd = [sys.executable, "-m", "jaxquad.cli", "tune", *map(str, args), "--quiet"]
    return subprocess.Popen(cmd, env=_env(), cwd=ROOT, **kw)


def _variant(tmp_path, name, **changes) -> Path:
    """The smoke config with top-level sections updated (``optimizer={"iterations": 9}``)."""
    data = tomllib.loads(SMOKE.read_text())
    for sec, vals in changes.items():  # merge into a section; "variables" is replaced
        merge = isinstance(vals, dict) and sec != "variables"
        data[sec] = {**data.get(sec, {}), **vals} if merge else vals
    lines = []
    for k, v in data.items():
        if not isinstance(v, dict):
            lines.append(f"{k} = {_toml(v)}")
    for k, v in data.items():
        if isinstance(v, dict):
            lines += [f"[{k}]", *(f"{kk} = {_toml(vv)}" for kk, vv in v.items())]
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def _toml(v):
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, dict):  # an inline table
        return "{" + ", ".join(f"{k} = {_toml(x)}" for k, x in v.items()) + "}"
    return repr(v)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """``(out, stdout)`` of ``jaxquad tune sweeps/tune_smoke.toml``, uninterrupted: the smoke
    test reads it and the kill/resume test compares against it."""
    out = tmp_path_factory.mktemp("tune") / "smoke"
    p = _tune(SMOKE, "--out", out, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stdout, stderr = p.communicate(timeout=600)
    assert p.returncode == 0, stderr
    return out, stdout


def test_smoke_run_through_the_cli(smoke_run):
    out, stdout = smoke_run
    for f in ("gains.toml", "history.csv", "timings.csv", "loss.png", "heldout.json"):
        assert (out / f).stat().st_size > 0, f
    assert "tracking_improvement" in stdout
    # gains.toml is a config fragment simulate accepts, with the tuned values
    cfg = jq.load_config(out / "gains.toml")
    hist = np.genfromtxt(out / "history.csv", delimiter=",", names=True)
    assert len(hist) == 14 and np.all(np.isfinite(hist["total"]))
    assert cfg.ptcm.gamma_f == [5, 6, 8, 6, 2, 2]  # not tuned: Table 2
    timings = np.genfromtxt(out / "timings.csv", delimiter=",", names=True)
    assert timings["iteration"][0] == -2  # the random search ran (once, before the loop)
    import json

    def _no_nan(c):
        raise AssertionError(f"heldout.json is not strict JSON: {c}")

    h = json.loads((out / "heldout.json").read_text(), parse_constant=_no_nan)
    assert h["loss_terms"]["effort"]["improvement"] is None  # 0 / 0: null, not NaN
    assert set(h["diverged"]) == {"tuned", "table2"}
    assert len(h["tracking_improvement_ci"]) == 2
    assert set(h["chattering_ratio"]) == {"u1", "u2", "u3", "u4"}
    st = json.loads((out / "stress.json").read_text(), parse_constant=_no_nan)
    # 14 iterations, validation every 2 (+ the final iterate), 2 starts: up to 16 candidates
    assert 1 <= len(st["candidates"]) <= 16 and st["passed"] >= 0
    # an existing non-empty --out without --resume is refused
    assert main(["tune", str(SMOKE), "--out", str(out)]) == 2


def test_resume_after_kill_is_bit_identical(smoke_run, tmp_path):
    """The smoke config killed (``kill -9``) after its checkpoint of iteration 4 or later,
    then ``--resume``: the same files as the uninterrupted run, bit for bit. The smoke
    config has the random-search initialiser (the resumed run restores the starts from the
    checkpoint instead of searching again) and the stress screen, whose candidates (every
    validated iterate) come back from the checkpoint: ``stress.json`` is bit-identical too."""
    ref, _ = smoke_run
    out = tmp_path / "killed"
    p = _tune(SMOKE, "--out", out)
    ckpt = out / "checkpoint.npz"
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and p.poll() is None:
        if ckpt.exists():
            try:
                it = int(np.load(ckpt)["iteration"])
            except (OSError, ValueError, KeyError):
                it = 0
            if it >= 4:
                break
        time.sleep(0.02)
    assert p.poll() is None, "the run ended before it could be killed"
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    killed_at = int(np.load(ckpt)["iteration"])
    assert 4 <= killed_at < 14
    assert not (out / "gains.toml").exists()
    assert _tune(SMOKE, "--out", out, "--resume").wait(timeout=600) == 0
    for f in ("gains.toml", "history.csv", "stress.json"):
        assert (out / f).read_bytes() == (ref / f).read_bytes(), f
    import json

    held = [json.loads((d / "heldout.json").read_text()) for d in (out, ref)]
    assert [h.pop("seconds") > 0 for h in held] == [True, True]  # the one wall-clock field
    assert held[0] == held[1]


def _stress(**fields) -> dict:
    return {"validation": {"stress": fields}}


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"bogus": 1}, "bogus"),
        ({"train": {"seeds": -2}}, "train.seeds"),
        ({"validation": {"seed_start": -1}}, "validation.seed_start"),
        ({"variables": {"lam": "all", "kappa": "all"}}, "variables.kappa"),
        ({"variables": {"lam": []}}, "variables.lam"),
        ({"variables": {}}, "variables"),
        ({"bounds": {"lam": [3.0, 1.0]}}, "bounds.lam"),
        ({"heldout": {"window": [0.4, 0.2]}}, "heldout.window"),
        ({"validation": {"seed_start": 1001}}, "validation.seed_start"),
        ({"optimizer": {"name": "newton"}}, "optimizer.name"),
        ({"controller": "pid"}, "controller"),
        ({"method": "bayes"}, "method"),
        ({"dtype": "float16"}, "dtype"),
        ({"starts": {"count": 0}}, "starts.count"),
        ({"starts": {"init": "grid"}}, "starts.init"),
        ({"starts": {"perturb": [2.0, 1.0]}}, "starts.perturb"),
        ({"optimizer": {"learning_rate": -0.1}}, "optimizer.learning_rate"),
        ({"train": {"window": [0.2, 0.9]}}, "train.window"),
        ({"train": {"dt": 0.5}}, "train.dt"),
        ({"loss": {"rho_tv": [1.0, 2.0]}}, "loss.rho_tv"),
        ({"loss": {"q": [1.0, 1.0, 1.0]}}, "loss.q"),
        ({"random": {"box": [0.0, 4.0]}}, "random.box"),
        ({"heldout": {"ci": 1.5}}, "heldout.ci"),
        ({"optimizer": {"per_channel": True}}, "optimizer.per_channel"),
        ({"loss": {"tv_per_seed": True, "tv_relative": False}}, "loss.tv_per_seed"),
        ({"random": {"loss": {"tv_per_seed": True}}}, "random.loss.tv_per_seed"),
        ({"random": {"loss": {"rho_x": 1.0}}}, "random.loss.rho_x"),
        ({"validation": {"window": [0.2, 0.9]}}, "validation.window"),
        ({"validation": {"duration": 1.0, "window": [0.5, 1.5]}}, "validation.window"),
        ({"optimizer": {"line_search": [0.0, 1.0, 1.0]}}, "optimizer.line_search"),
        ({"optimizer": {"line_search": [-1.0, 1.0]}}, "optimizer.line_search.0"),
        ({"validation": {"max_chattering": [1.0, -1.0, 1.0, 1.0]}}, "validation.max_chattering.1"),
        ({"validation": {"max_chattering_seed": [2.0, 2.0]}}, "validation.max_chattering_seed"),
        ({"validation": {"max_diverged": -1}}, "validation.max_diverged"),
        (_stress(scale=0.0), "validation.stress.scale"),
        (
            {"validation": {"stress": {"seeds": 4, "seed_start": 200000}}},
            "validation.stress.seed_start",
        ),
        (
            {"validation": {"stress": {"family": {"d14_amp": [2.0, 1.0]}}}},
            "validation.stress.family",
        ),
        (
            {"validation": {"stress": {"max_extra_diverged": -1}}},
            "validation.stress.max_extra_diverged",
        ),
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


FIELDS = ("lam", "gamma_f", "gamma_g", "gamma_eta", "gamma_alpha", "gamma_mu", "N")


@pytest.fixture(scope="module")
def f64_problem():
    """Float64, 0.3 s, 2 seeds; start 0 Table 2, start 1 with lam x 30 (diverges)."""
    assert jax.config.jax_enable_x64
    cfg = parse_tune_config(
        dict(
            dtype="float64",
            variables={f: "all" for f in FIELDS},
            starts=dict(count=2),
            train=dict(duration=0.3, window=[0.1, 0.3], seeds=2, remat_block=0),
            heldout=dict(seeds=0),
        )
    )
    pb = make_problem(cfg)
    th0 = pb.space.to_log(pb.params.gains)
    theta = np.stack([th0, th0 + np.log(np.r_[np.full(6, 30.0), np.ones(36)])])
    seeds = jnp.arange(1000, 1002)
    f = jax.jit(lambda t: objective(pb, pb.params, pb.scenario, t, seeds))
    g = jax.jit(jax.grad(lambda t: f(t)[0]))
    return pb, theta, f, np.asarray(g(theta))


def test_gradient_matches_central_differences_for_every_log_gain(f64_problem):
    """Measured (0.3 s, float64): at h = 1e-6, |fd - g| <= 5e-8 max|g| for all 42 entries and
    relative error <= 2e-6 median; the worst relative errors are on gamma_g (|g| ~ 1e-9)."""
    pb, theta, f, G = f64_problem
    assert pb.space.size == 42
    h = 1e-6
    fd = np.zeros(pb.space.size)
    for j in range(pb.space.size):
        e = np.zeros_like(theta)
        e[0, j] = h
        fd[j] = (float(f(theta + e)[0]) - float(f(theta - e)[0])) / (2 * h)
    scale = np.abs(G[0]).max()
    np.testing.assert_allclose(G[0], fd, rtol=1e-3, atol=1e-6 * scale)


def test_no_nan_gradient_when_a_start_diverges(f64_problem):
    pb, theta, f, G = f64_problem
    _, terms = f(theta)
    assert int(terms["diverged"][1]) == 2 and int(terms["diverged"][0]) == 0
    assert np.all(np.isfinite(G))
    assert np.isfinite(float(terms["total"][1]))


def test_loss_terms_against_a_hand_computed_example():
    """Every term of tune.loss on made-up metrics (G=2 gain sets, S=3 seeds, one window)
    against an explicit NumPy loop over seeds and axes."""
    from jaxquad.tune.loss import loss_terms, weights

    rng = np.random.default_rng(3)
    m = {
        "ms": rng.uniform(0, 1e-4, (2, 3, 1, 6)),
        "effort": rng.uniform(0, 10, (2, 3, 1, 4)),
        "du_ms": rng.uniform(0, 1e-6, (2, 3, 1, 4)),
        "chattering": rng.uniform(0, 1, (2, 3, 1, 4)),
        "divergence_penalty": rng.uniform(0, 1e-3, (2, 3, 1)),
    }
    lc = parse_tune_config(
        dict(
            loss=dict(
                q=[1, 2, 3, 4, 5, 6],
                rho_u=[1e-3, 0, 0, 0],
                rho_c=7.0,
                rho_tv=[0, 1, 2, 3],
                tv_free=[0, 0.5, 0, 0.4],
            )
        )
    ).loss
    t = {k: np.asarray(v) for k, v in loss_terms(m, weights(lc, jnp.float64)).items()}
    for g in range(2):
        pos = att = eff = cha = div = 0.0
        mean_ch = m["chattering"][g, :, 0].mean(0)
        cha = sum(j * max(mean_ch[j] - free, 0.0) for j, free in enumerate([0, 0.5, 0, 0.4]))
        for s in range(3):
            ms = m["ms"][g, s, 0]
            pos += (1 * ms[0] + 5 * ms[4] + 6 * ms[5]) / 3  # z, x, y
            att += (2 * ms[1] + 3 * ms[2] + 4 * ms[3]) / 3  # phi, theta, psi
            eff += 1e-3 * m["effort"][g, s, 0, 0] / 3
            du = m["du_ms"][g, s, 0]
            cha += sum(7.0 * du[j] for j in range(4)) / 3
            div += 1.0 * m["divergence_penalty"][g, s, 0] / 3
        ref = dict(position=pos, attitude=att, effort=eff, chatter=cha, divergence=div)
        for k, v in ref.items():
            np.testing.assert_allclose(t[k][g], v, rtol=1e-12, err_msg=k)
        np.testing.assert_allclose(t["total"][g], sum(ref.values()), rtol=1e-12)


def test_channel_losses_by_hand_and_composition_by_brute_force():
    """``channel_losses`` against an explicit loop (channel u2 = phi and y; u3 = theta and
    x), summing to ``total``; ``search.compose`` against a brute-force pick per column."""
    from jaxquad.tune.loss import channel_losses, loss_terms, weights
    from jaxquad.tune.search import compose

    rng = np.random.default_rng(5)
    G, S = 5, 3
    m = {
        "ms": rng.uniform(0, 1e-4, (G, S, 1, 6)),
        "effort": rng.uniform(0, 10, (G, S, 1, 4)),
        "du_ms": rng.uniform(0, 1e-6, (G, S, 1, 4)),
        "chattering": rng.uniform(0, 1, (G, S, 1, 4)),
        "divergence_penalty": rng.uniform(0, 1e-3, (G, S, 1)),
    }
    loss = dict(q=[1, 2, 3, 4, 5, 6], rho_u=1e-3, rho_c=7.0, rho_tv=[0, 1, 2, 3])
    lc = parse_tune_config(dict(loss=loss | dict(tv_free=[0, 0.5, 0, 0.4]))).loss
    w = weights(lc, jnp.float64)
    ch = np.array(channel_losses(m, w))
    axes = {0: [0], 1: [1, 5], 2: [2, 4], 3: [3]}  # u1: z, u2: phi y, u3: theta x, u4: psi
    q, free = [1, 2, 3, 4, 5, 6], [0, 0.5, 0, 0.4]
    for g in range(G):
        for j, ax in axes.items():
            ref = sum(q[i] * m["ms"][g, :, 0, i].mean() for i in ax)
            ref += 1e-3 * m["effort"][g, :, 0, j].mean() + 7.0 * m["du_ms"][g, :, 0, j].mean()
            ref += j * max(m["chattering"][g, :, 0, j].mean() - free[j], 0.0)
            ref += m["divergence_penalty"][g, :, 0].mean() / 4
            np.testing.assert_allclose(ch[g, j], ref, rtol=1e-12)
    np.testing.assert_allclose(ch.sum(1), loss_terms(m, w)["total"], rtol=1e-12)

    entries = [("lam", i) for i in range(6)] + [("gamma_mu", 5), ("gamma_f", 0)]
    thetas = rng.normal(size=(G, len(entries)))
    ch[2, 1] = np.nan  # a non-finite score is never picked
    comp = compose(thetas, ch, entries)
    for col, (_, axis) in enumerate(entries):
        j = next(j for j, ax in axes.items() if axis in ax)
        scores = [ch[g, j] if np.isfinite(ch[g, j]) else np.inf for g in range(G)]
        assert comp[col] == thetas[int(np.argmin(scores)), col]


def test_clip_by_norm_matches_optax_and_survives_float32_overflow():
    from jaxquad.tune.loop import clip_by_norm

    g = jnp.asarray([3.0, -4.0, 12.0], jnp.float32)  # |g| = 13
    for c in (1.0, 13.0, 100.0):
        ref, _ = optax.clip_by_global_norm(c).update(g, optax.EmptyState())
        got, _ = clip_by_norm(c).update(g, optax.EmptyState())
        np.testing.assert_allclose(got, ref, rtol=1e-6)
    big = g * 1e20  # sum of squares overflows float32; the direction must survive
    got, _ = clip_by_norm(1.0).update(big, optax.EmptyState())
    np.testing.assert_allclose(got, np.array([3, -4, 12]) / 13, rtol=1e-6)
    assert np.all(np.asarray(clip_by_norm(1.0).update(g * 0, None)[0]) == 0)


TUNE_EXAMPLES = sorted((ROOT / "sweeps").glob("tune_*.toml"))


@pytest.mark.parametrize("path", TUNE_EXAMPLES, ids=lambda p: p.name)
def test_example_tune_configs_parse(path):
    cfg = parse_tune_config(tomllib.loads(path.read_text()))
    assert cfg.controller in ("ptcm", "cmtc")
    if path.name == "tune_composed.toml":
        assert cfg.method == "random" and cfg.random.compose


@pytest.fixture(scope="module")
def smoke_ranking():
    """``(data, cfg, problem, ranking)``: ``rank_random`` on the smoke problem at 0.1 s, 5
    samples x 2 rounds with composition (13 sets), 4 of them re-ranked on validation; the
    search ranks by its own loss (``random.loss``: z weighted 3x)."""
    from jaxquad.tune.search import rank_random

    data = tomllib.loads(SMOKE.read_text())
    del data["validation"]["stress"]
    data["train"] |= {"duration": 0.1, "window": [0.0, 0.1]}
    data["random"] = {"samples": 5, "chunk": 4, "compose": True, "rounds": 2, "shrink": 0.5}
    data["random"]["loss"] = {"q": [3.0, 1.0, 1.0, 1.0, 1.0, 1.0]}
    data["starts"] = {"count": 4}
    data["method"] = "random"
    cfg = parse_tune_config(data)
    pb = make_problem(cfg)
    return data, cfg, pb, rank_random(cfg, pb)


def test_random_rounds_and_composition_on_the_smoke_problem(smoke_ranking):
    """``rank_random`` with ``compose`` and 2 rounds: the rows are round 1 (base + samples),
    the composed set, round 2 (inside the shrunk box around the best of what came before),
    the composed set over all; each composed row is ``compose`` of the rows before it, and
    every row's total is its own forward evaluation by ``random.loss`` (not ``[loss]``)."""
    from jaxquad.tune.loop import train_seeds
    from jaxquad.tune.problem import search_problem
    from jaxquad.tune.search import compose

    _, cfg, loop_pb, rk = smoke_ranking
    pb = search_problem(cfg, loop_pb)
    np.testing.assert_array_equal(np.asarray(pb.weights["q"]), [3.0, 1, 1, 1, 1, 1])
    n = pb.space.size
    assert rk.thetas.shape == (6 + 1 + 5 + 1, n) and rk.totals.shape == (13,)
    np.testing.assert_array_equal(rk.thetas[0], pb.space.to_log(pb.params.gains))
    # the scores again, by one more evaluation of every row, with the per-channel split
    seeds = jnp.asarray(train_seeds(cfg, 0))
    f = jax.jit(lambda th: objective(pb, pb.params, pb.scenario, th, seeds, channels=True)[1])
    terms = [f(jnp.asarray(rk.thetas[i : i + 1], pb.dtype)) for i in range(13)]
    tot = np.array([float(t["total"][0]) for t in terms])
    ch = np.array([np.asarray(t["channels"][0], np.float64) for t in terms])
    np.testing.assert_allclose(rk.totals, tot, rtol=1e-6)
    other = objective(loop_pb, pb.params, pb.scenario, rk.thetas[:1], seeds)[1]["total"]
    assert float(other[0]) < tot[0] / 1.01  # [loss] weighs z 1x: a different ranking loss
    np.testing.assert_allclose(rk.thetas[6], compose(rk.thetas[:6], ch[:6], pb.space.entries))
    np.testing.assert_allclose(rk.thetas[12], compose(rk.thetas[:12], ch[:12], pb.space.entries))
    centre = rk.thetas[int(np.argmin(tot[:7]))]
    d = rk.thetas[7:12] - centre
    assert np.all(np.abs(d) <= np.log(4.0) * 0.5 + 1e-12) and np.abs(d).max() > 0.1


@pytest.mark.parametrize("per_channel", [False, True])
def test_line_search_picks_the_brute_force_best_multiplier(f64_problem, per_channel):
    """``loop.line_search`` against a by-hand search: each candidate theta + a * upd
    evaluated on its own, the best multiplier by total loss (or per input channel, each
    entry moved by its channel's best multiplier). Start 1 diverges: its finite
    candidates still rank."""
    from jaxquad.tune.loop import line_search
    from jaxquad.tune.loss import CHANNEL_OF_AXIS

    pb, theta, f, G = f64_problem
    seeds = jnp.arange(1000, 1002)
    alphas = (0.0, 0.5, 2.0)
    upd = -0.05 * np.sign(G)
    new, mult = jax.jit(
        lambda th, u: line_search(pb, pb.params, pb.scenario, th, u, seeds, alphas, per_channel)
    )(theta, upd)
    channel = np.array([CHANNEL_OF_AXIS[i] for _, i in pb.space.entries])
    for k in range(2):
        cand = [np.clip(theta[k] + a * upd[k], pb.space.log_lo, pb.space.log_hi) for a in alphas]
        terms = [objective(pb, pb.params, pb.scenario, c[None], seeds, True)[1] for c in cand]
        if per_channel:
            score = np.array([np.asarray(t["channels"][0]) for t in terms])  # (A, 4)
        else:
            score = np.array([[float(t["total"][0])] * 4 for t in terms])
        pick = np.argmin(score, 0)
        assert len(set(pick)) > 1 or not per_channel or k == 1  # the split does something
        want = np.array([cand[pick[channel[j]]][j] for j in range(len(channel))])
        np.testing.assert_array_equal(np.asarray(new[k]), want)
        np.testing.assert_array_equal(np.asarray(mult[k]), np.asarray(alphas)[pick])


def test_relative_chattering_allowance_is_the_base_index_on_the_same_seeds(f64_problem):
    """``loss.tv_relative``: the hinge allowance is ``tv_free`` x the base gains' seed-mean
    chattering index on the same seeds, i.e. the absolute hinge with that allowance computed
    by a separate evaluation of the base gains; no gradient flows through the allowance."""
    pb, theta, f, G = f64_problem
    seeds = jnp.arange(1000, 1002)
    m0 = jq.evaluate(
        pb.controller, pb.params, pb.scenario, seeds,
        jax.tree.map(lambda a: a[None], pb.params.gains), family=pb.family, cfg=pb.sim,
    )  # fmt: skip
    base_tv = np.mean(np.asarray(m0["chattering"])[0, :, 0], 0)
    ratio = np.array([0.0, 0.8, 0.9, 1.1])
    w = dict(pb.weights, rho_tv=jnp.asarray([0.0, 2.0, 3.0, 4.0]))
    rel = pb._replace(weights=dict(w, tv_free=jnp.asarray(ratio)), tv_relative=True)
    ab = pb._replace(weights=dict(w, tv_free=jnp.asarray(ratio * base_tv)))
    # value and the derivative along the gradient's sign pattern (forward mode: a much
    # smaller program to compile than value_and_grad, and a full-rank check of the hinge)
    v = jnp.asarray(np.sign(G[:1]))

    def jvp(q):
        obj = lambda u: objective(q, pb.params, pb.scenario, u, seeds)[0]  # noqa: E731
        return jax.jit(lambda t: jax.jvp(obj, (t,), (v,)))(theta[:1])

    (vr, dr), (va, da) = jvp(rel), jvp(ab)
    # start 0 is the base: the 0.8 x allowance on u2 binds
    assert float(vr) > float(f(theta)[1]["total"][0]) + 1e-6
    np.testing.assert_allclose(float(vr), float(va), rtol=1e-12)
    np.testing.assert_allclose(float(dr), float(da), rtol=1e-9)


def test_per_seed_chattering_hinge_is_the_log_ratio_above_the_base_seed_by_seed(f64_problem):
    """``loss.tv_per_seed``: the hinge is ``rho_tv_j mean_s max(0, log(c_sj / (tv_free_j
    c0_sj)))`` with ``c0`` the base gains' index on the same seed, written here from two
    ``jq.evaluate`` calls; value and the derivative along the gradient's sign pattern
    (forward mode), for the base gains (start 0: ratio 1 on every seed, so a 0.9
    allowance binds on every seed and 1.1 on none) and lam x 30 (start 1, diverges)."""
    # measured: start 0 value 0.6322, slope -11.71, both equal to the print precision; start 1
    # (it diverges) 0 and 0
    pb, theta, f, G = f64_problem
    seeds = jnp.arange(1000, 1002)
    ratio = jnp.asarray([0.0, 0.9, 1.1, 0.9])
    rho = jnp.asarray([0.0, 2.0, 3.0, 4.0])
    w = dict(pb.weights, rho_tv=rho, tv_free=ratio)
    q = pb._replace(weights=w, tv_relative=True, tv_per_seed=True)
    ev = lambda g: jq.evaluate(pb.controller, pb.params, pb.scenario, seeds, g,  # noqa: E731
                               family=pb.family, cfg=pb.sim)["chattering"][:, :, 0]  # fmt: skip
    c0 = ev(jax.tree.map(lambda a: a[None], pb.params.gains))[0]  # (S, 4)

    def by_hand(t):  # u2..u4 (u1 has rho 0); a seed with index 0 (frozen at t = 0) counts 0
        c = ev(pb.space.from_log(t, pb.params.gains))[..., 1:]  # (K, S, 3)
        pos = c > 0
        lr = jnp.log(jnp.where(pos, c, 1.0)) - jnp.log(ratio[1:] * c0[:, 1:])
        return jnp.sum(rho[1:] * jnp.mean(jnp.where(pos, jnp.maximum(lr, 0.0), 0.0), 1), -1)

    def chatter(t):
        return objective(q, pb.params, pb.scenario, t, seeds)[1]["chatter"]

    v = jnp.asarray(np.sign(G))
    (hv, hd), (ov, od) = [jax.jit(lambda t, g=g: jax.jvp(g, (t,), (v,)))(theta)
                          for g in (by_hand, chatter)]  # fmt: skip
    want0 = float(np.log(1 / 0.9)) * (2.0 + 4.0)  # start 0: u2, u4 at 0.9, u3 free
    np.testing.assert_allclose(float(ov[0]), want0, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(ov), np.asarray(hv), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(od), np.asarray(hd), rtol=1e-9, atol=1e-12)
    assert abs(float(od[0])) > 1e-6  # the hinge has a slope at the base gains


def test_hard_chattering_limit_picks_the_best_feasible_set_by_hand(smoke_ranking, monkeypatch):
    """``validation.max_chattering`` (seed-mean) and ``max_chattering_seed`` (seed by seed)
    in random search: the top sets and the base gains evaluated together by
    ``jq.evaluate`` on the validation seeds; a set whose chattering index exceeds ratio x
    the base's on any input (seed-mean, or on any one seed) is dropped, the best of the
    rest wins. A limit that binds on the unconstrained winner moves the pick; a limit
    nothing meets leaves the base gains."""
    from jaxquad.tune import search
    from jaxquad.tune.loop import Limits, feasible_loss, val_seeds
    from jaxquad.tune.loss import loss_terms

    data, cfg, pb, rk = smoke_ranking
    monkeypatch.setattr(search, "rank_random", lambda *a, **k: rk)  # the same ranking
    top = np.argsort(rk.totals, kind="stable")[:4]
    sets = np.concatenate([rk.thetas[:1], rk.thetas[top]])  # the base, then the top 4
    g = pb.space.from_log(jnp.asarray(sets, pb.dtype), pb.params.gains)
    vs = jnp.asarray(val_seeds(cfg))
    m = jq.evaluate(pb.controller, pb.params, pb.scenario, vs, g, family=pb.family,
                    cfg=pb.val_sim)  # fmt: skip
    tots = np.asarray(loss_terms(m, pb.weights)["total"], np.float64)[1:]
    per_seed = np.asarray(m["chattering"], np.float64)[:, :, 0]  # (5, S, 4)
    free = int(np.argmin(tots))
    for key, ratios in (
        ("max_chattering", np.mean(per_seed[1:], 1) / np.mean(per_seed[0], 0)),  # (4, 4)
        ("max_chattering_seed", np.max(per_seed[1:] / per_seed[0], 1)),  # worst seed
    ):
        # a limit on u2..u4 just below the unconstrained winner's worst ratio there
        lim = float(np.max(ratios[free, 1:])) * 0.999
        ok = np.all(ratios[:, 1:] <= lim, 1)
        assert ok.any() and not ok[free], f"{key}: pick a seed/box where the limit binds"
        want = top[np.argmin(np.where(ok, tots, np.inf))]
        d = dict(data, validation={**data["validation"], key: [1e9, lim, lim, lim]})
        res = search.run_random(parse_tune_config(d), pb)
        assert res.start == want != top[free], key
        np.testing.assert_array_equal(res.theta, rk.thetas[want])
        np.testing.assert_allclose(res.val_loss, np.where(ok, tots, np.inf), rtol=1e-6)
    # nothing feasible: inf everywhere, and run_random falls back to row 0 (the base)
    ch, chs = np.mean(per_seed[1:], 1), per_seed[1:]
    dv = np.array([0, 1, 0, 2])  # diverged validation seeds per set (made up)
    for lim in (Limits(mean=np.zeros(4)), Limits(seed=np.zeros(chs.shape[1:]))):
        assert not np.isfinite(feasible_loss(tots, ch, chs, dv, lim)).any()
    np.testing.assert_array_equal(feasible_loss(tots, ch, chs, dv, None), tots)
    # validation.max_diverged: a set diverging on more seeds than allowed is dropped
    want = np.where(dv <= 1, tots, np.inf)
    np.testing.assert_array_equal(feasible_loss(tots, ch, chs, dv, Limits(diverged=1)), want)
    np.testing.assert_array_equal(feasible_loss(tots, ch, chs, dv, Limits(diverged=0))[[1, 3]],
                                  [np.inf, np.inf])  # fmt: skip


def test_stress_verdict_closed_form():
    """``stress._verdict``: divergences beyond the base's, the worst per-seed ratio over the
    seeds neither diverged on, x / 0 = inf and 0 / 0 = 1."""
    from types import SimpleNamespace

    from jaxquad.tune.stress import _verdict

    ch = np.ones((4, 3, 4))  # the base, then sets 1..3; 3 seeds; u1..u4
    dv = np.zeros((4, 3), bool)
    dv[0, 1] = True  # the base diverges on seed 1
    ch[0, 2, 1] = 0.0  # and has no u2 chattering on seed 2
    ch[1, 0, 2] = 3.0  # set 1: u3 three times the base's on seed 0,
    dv[1, 1] = dv[1, 2] = True  # diverges on seeds 1 and 2: one more than the base
    ch[2, 1, :] = 50.0  # set 2 bursts on seed 1, where the base diverged: not counted
    ch[2, 2, 1] = 0.0  # and has no u2 chattering on seed 2 either: 0 / 0
    ch[3, 2, 1] = 0.5  # set 3 chatters on u2 on seed 2 where the base does not: 0.5 / 0
    st = SimpleNamespace(max_chattering_seed=[np.inf, 2.0, 2.0, 2.0], max_extra_diverged=0)
    passed, extra, worst = _verdict(ch, dv, st)
    np.testing.assert_array_equal(extra, [1, -1, -1])
    np.testing.assert_array_equal(worst[0], [1.0, 1.0, 3.0, 1.0])  # seed 0 only
    np.testing.assert_array_equal(worst[1], [1.0, 1.0, 1.0, 1.0])
    np.testing.assert_array_equal(worst[2], [1.0, np.inf, 1.0, 1.0])
    np.testing.assert_array_equal(passed, [False, True, False])
    st.max_extra_diverged, st.max_chattering_seed = 1, [np.inf, 3.0, 3.0, 3.0]
    np.testing.assert_array_equal(_verdict(ch, dv, st)[0], [True, True, False])


def test_stress_screen_picks_the_first_candidate_that_passes_by_hand(smoke_ranking, monkeypatch):
    """``validation.stress`` in random search: the re-ranked sets in validation order and
    the base gains evaluated by ``jq.evaluate`` on the stressed family (amplitudes x 1.5); a
    per-seed chattering limit just below the validation winner's worst ratio there moves
    the pick to the first set in validation order within it; none passing: the base."""
    from jaxquad.tune import search
    from jaxquad.tune.config import STRESS_SCALED
    from jaxquad.tune.loop import feasible_loss, val_seeds, validation_terms

    data, cfg, pb, rk = smoke_ranking
    monkeypatch.setattr(search, "rank_random", lambda *a, **k: rk)
    top = np.argsort(rk.totals, kind="stable")[:4]
    p, sc = pb.params, pb.scenario
    th = jnp.asarray(rk.thetas[top], pb.dtype)
    vals = validation_terms(pb)(th, jnp.asarray(val_seeds(cfg)), pb.weights["tv_free"], p, sc)
    order = top[np.argsort(feasible_loss(*vals, None), kind="stable")]  # validation order
    stress = {"seeds": 3, "seed_start": 300000, "scale": 1.5, "chunk": 2}
    c = parse_tune_config(dict(data, validation={**data["validation"], "stress": stress}))
    fam = c.stress_family()
    for f in STRESS_SCALED:
        assert getattr(fam, f) == tuple(1.5 * a for a in getattr(pb.family, f))
    g = pb.space.from_log(jnp.asarray(rk.thetas[order], pb.dtype), p.gains)
    g = jq.stack_gains([p.gains, *(jax.tree.map(lambda a, i=i: a[i], g) for i in range(4))])
    seeds = np.arange(300000, 300003, dtype=np.int32)
    m = jq.evaluate(pb.controller, p, sc, seeds, g, family=fam, cfg=pb.val_sim)
    ch = np.asarray(m["chattering"], np.float64)[:, :, 0]
    assert not np.asarray(m["diverged"]).any(), "pick a scale where nothing diverges"
    worst = np.max(ch[1:] / ch[0], 1)  # (4, 4) per candidate, per input
    lim = float(np.max(worst[0, 1:])) * 0.999  # the validation winner fails
    ok = np.all(worst[:, 1:] <= lim, 1)
    assert ok.any() and not ok[0], "pick a scale where the limit binds"
    stress["max_chattering_seed"] = [1e9, lim, lim, lim]
    c = parse_tune_config(dict(data, validation={**data["validation"], "stress": stress}))
    res = search.run_random(c, pb)
    first = int(np.argmax(ok))
    assert res.start == order[first] and res.stress["passed"] == first
    np.testing.assert_array_equal(res.theta, rk.thetas[order[first]])
    got = np.array([x["worst_chattering_ratio"] for x in res.stress["candidates"]])
    np.testing.assert_allclose(got, worst[: len(got)], rtol=1e-6)
    assert len(got) == 2 * (first // 2 + 1)  # stopped at the chunk with the pass
    stress["max_chattering_seed"] = 0.0  # nothing passes: the base gains (row 0)
    c = parse_tune_config(dict(data, validation={**data["validation"], "stress": stress}))
    res = search.run_random(c, pb)
    assert res.start == 0 and res.stress["passed"] == -1 and len(res.stress["candidates"]) == 4


def test_a_result_that_is_the_base_gains_is_them_bit_for_bit(monkeypatch, tmp_path):
    """When tuning falls back to the base gains (nothing met the limits), ``gains.toml`` is
    Table 2 exactly: exp(log(x)) in float32 is not x for every gain (gamma_eta and
    gamma_alpha of Table 2 came back 1 ulp off before)."""
    from jaxquad.tune import loop
    from jaxquad.tune.api import tune

    data = tomllib.loads(SMOKE.read_text())
    data["variables"] = {
        f: "all" for f in ("lam", "gamma_f", "gamma_eta", "gamma_alpha", "gamma_mu")
    }
    data["heldout"] = {"seeds": 0}
    del data["validation"]["stress"]
    cfg = parse_tune_config(data)

    def fallback(cfg, problem, *a, **k):
        theta = problem.space.to_log(problem.params.gains)
        return loop.TuneResult(theta, -1, np.full(2, np.inf), (), np.zeros((0, 0)), [])

    monkeypatch.setattr(loop, "run_gradient", fallback)
    res = tune(cfg, tmp_path / "out")
    base = jq.make("ptcm", dtype="float32")[1].gains
    written = jq.make("ptcm", config=tmp_path / "out" / "gains.toml", dtype="float32")[1].gains
    for f in base._fields:
        np.testing.assert_array_equal(
            np.asarray(getattr(res.gains, f)), np.asarray(getattr(base, f))
        )
        np.testing.assert_array_equal(np.asarray(getattr(written, f)), np.asarray(getattr(base, f)))
    # and what the fix is for: the round trip through float32 log-gains is not exact
    pb = res.problem
    g = pb.space.from_log(np.asarray(pb.space.to_log(base), np.float32), base)
    assert any(
        not np.array_equal(np.asarray(getattr(g, f)), np.asarray(getattr(base, f)))
        for f in base._fields
    )
