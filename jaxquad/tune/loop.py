"""The optax outer loop: K starts advanced together, validation picks the best, checkpoints.

One iteration is one compiled ``jax.value_and_grad`` of :func:`~jaxquad.tune.problem.objective`
over K x S lanes, then the optimizer update vmapped over the K starts:
``apply_if_finite(chain(clip_by_norm, <optimizer>(schedule)))`` (non-finite updates are
skipped and counted per start), times a per-start learning-rate multiplier (the
"learning-rate sets": every optax optimizer here ends in a scale by its learning rate). The
iterate is projected onto the log-space box after each step.

With ``optimizer.line_search`` = (a_1..a_A) the step is a batched line search along that
update: the A points ``theta + a_i * update`` are evaluated forward in the same compiled
program, on the same training seeds (K x A x S lanes), and the best is the next iterate
(a non-finite loss is never picked; include 0 to allow standing still).
``optimizer.per_channel`` picks the multiplier per input channel instead, from the loss
split by channel (:func:`~jaxquad.tune.loss.channel_losses`): the entries of the axes of
channel j move by the multiplier that was best for channel j (the composition of
:mod:`jaxquad.tune.search`, along a line).

Training seeds of iteration ``i`` are ``seed_start + i S + arange(S)`` ("stream") or
``seed_start + arange(S)`` ("pool"): a function of the iteration only, so a resumed run sees
exactly the seeds of an uninterrupted one. A checkpoint (atomic ``.npz``) holds the
iteration, the iterates, every optimizer-state leaf, the best-so-far iterates and the
history rows; resuming from it reproduces the uninterrupted run bit for bit.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxquad.files import atomic_savez
from jaxquad.tune import stress
from jaxquad.tune.loss import TERMS, entry_channels
from jaxquad.tune.problem import Problem, base_chattering, chattering_allowance, objective

__all__ = ["make_optimizer", "initial_thetas", "run_gradient", "TuneResult", "CHECKPOINT"]

CHECKPOINT = "checkpoint.npz"


def _norm(g):
    """The 2-norm of a flat gradient, scaled by its largest entry first: finite wherever
    every entry is (a float32 gradient of ~1e20 would overflow ``sum(g**2)``)."""
    m = jnp.max(jnp.abs(g))
    safe = jnp.where(m > 0, m, 1.0)
    return jnp.where(m > 0, m * jnp.sqrt(jnp.sum(jnp.square(g / safe))), 0.0)


class TuneResult(NamedTuple):
    theta: np.ndarray  # (n,) best log-gains (validation)
    start: int  # index of the winning start (-1: the base gains, no set met the limit)
    val_loss: np.ndarray  # (K,) best validation loss of each start
    columns: tuple[str, ...]  # history.csv header
    rows: np.ndarray  # (iterations, len(columns)) float64
    timings: list[tuple]  # (iteration, seconds) with iteration -1 = compile
    stress: dict | None = None  # validation.stress: the screen's verdicts (stress.json)


def clip_by_norm(max_norm: float) -> optax.GradientTransformation:
    """``optax.clip_by_global_norm`` for one flat update, with the overflow-safe
    :func:`_norm` (optax's ``sum(g**2)`` overflows in float32 and turns the update into 0)."""

    def update(updates, state, params=None):
        n = _norm(updates)
        scale = jnp.where(n > max_norm, max_norm / jnp.where(n > 0, n, 1.0), 1.0)
        return updates * scale.astype(updates.dtype), state

    return optax.GradientTransformation(lambda params: optax.EmptyState(), update)


def make_optimizer(ocfg) -> optax.GradientTransformation:
    """``apply_if_finite(chain(clip_by_norm, <name>(schedule)))`` from the config."""
    lr, n = ocfg.learning_rate, max(ocfg.iterations, 1)
    schedule = {
        "constant": lambda: lr,
        "cosine": lambda: optax.cosine_decay_schedule(lr, n, alpha=ocfg.decay),
        "exponential": lambda: optax.exponential_decay(lr, n, ocfg.decay),
        "warmup_cosine": lambda: optax.warmup_cosine_decay_schedule(
            0.0, lr, max(1, n // 10), n, lr * ocfg.decay
        ),
    }[ocfg.schedule]()
    inner = optax.chain(clip_by_norm(ocfg.clip_norm), getattr(optax, ocfg.name)(schedule))
    return optax.apply_if_finite(inner, max_consecutive_errors=2**30)


def initial_thetas(cfg, problem: Problem, progress=None) -> tuple[np.ndarray, np.ndarray, list]:
    """``(theta0 (K, n), lr_mult (K,), timings)``: start 0 is the base gains (if
    ``starts.table2``); the others are the base times log-uniform multipliers in
    ``starts.perturb`` per entry (``starts.init = "perturb"``) or the best sets of a random
    search (``"random"``: :func:`~jaxquad.tune.search.rank_random` on the training seeds of
    iteration 0; its timings are returned, iteration -2)."""
    K, space = cfg.starts.count, problem.space
    base = space.to_log(problem.params.gains)
    timings = []
    if cfg.starts.init == "random":
        from jaxquad.tune.search import rank_random  # search imports this module

        t0 = time.perf_counter()
        rk = rank_random(cfg, problem, progress)
        timings.append((-2, time.perf_counter() - t0))
        order = np.argsort(rk.totals, kind="stable")
        order = order[order != 0] if cfg.starts.table2 else order  # row 0 is the base
        theta = rk.thetas[np.resize(order, K)]
    else:
        rng = np.random.default_rng(cfg.seed)
        lo, hi = np.log(cfg.starts.perturb)
        theta = base + rng.uniform(lo, hi, size=(K, space.size))
    if cfg.starts.table2:
        theta = np.concatenate([base[None], theta[: K - 1]])
    theta = np.clip(theta, space.log_lo, space.log_hi)
    return theta, lr_multipliers(cfg), timings


def lr_multipliers(cfg) -> np.ndarray:
    """(K,) per-start learning rate / ``optimizer.learning_rate`` (``starts.learning_rates``
    cycled over the starts)."""
    rates = cfg.starts.learning_rates or [cfg.optimizer.learning_rate]
    K = cfg.starts.count
    return np.array([rates[k % len(rates)] for k in range(K)]) / cfg.optimizer.learning_rate


def train_seeds(cfg, it: int) -> np.ndarray:
    t = cfg.train
    first = t.seed_start + (it * t.seeds if t.seed_mode == "stream" else 0)
    return np.arange(first, first + t.seeds, dtype=np.int32)


def val_seeds(cfg) -> np.ndarray:
    v = cfg.validation
    return np.arange(v.seed_start, v.seed_start + v.seeds, dtype=np.int32)


class Limits(NamedTuple):
    """The hard limits at selection, on the validation seeds and window: ``mean`` (4,) on a
    set's seed-mean chattering index (``validation.max_chattering``), ``seed`` (S, 4) on
    each seed's index (``validation.max_chattering_seed``), both in TV / s; ``diverged``
    on the number of validation seeds a set diverges on (``validation.max_diverged``).
    None: off."""

    mean: np.ndarray | None = None
    seed: np.ndarray | None = None
    diverged: int | None = None


def validation_reference(cfg, problem: Problem):
    """``(tv_free (4,), limits)``: on the validation seeds and window, the loss's chattering
    allowance (:func:`~jaxquad.tune.problem.chattering_allowance`) and the :class:`Limits`
    (None when all are off): ``validation.max_chattering`` x the base gains' seed-mean
    index, ``validation.max_chattering_seed`` x the base gains' index seed by seed,
    ``validation.max_diverged``. The validation seeds are fixed, so the base gains are
    rolled out once per run, and only when ``loss.tv_relative`` or a chattering limit
    needs them."""
    v, tv_free = cfg.validation, problem.weights["tv_free"]
    mean = seed = None
    if v.max_chattering is not None or v.max_chattering_seed is not None or problem.tv_relative:

        def f(s, p, sc):
            c = base_chattering(problem, p, sc, s, problem.val_sim, per_seed=True)
            return c, jnp.mean(c, 0)

        seeds = jnp.asarray(val_seeds(cfg))
        per_seed, base = jax.jit(f)(seeds, problem.params, problem.scenario)
        per_seed = np.asarray(per_seed, np.float64)
        if problem.tv_relative:
            tv_free = tv_free * (jnp.asarray(per_seed) if problem.tv_per_seed else base)
        ratio = lambda r: np.broadcast_to(np.asarray(r, np.float64), (4,))  # noqa: E731
        if v.max_chattering is not None:
            mean = ratio(v.max_chattering) * np.asarray(base)
        if v.max_chattering_seed is not None:
            seed = ratio(v.max_chattering_seed) * per_seed
    if mean is None and seed is None and v.max_diverged is None:
        return tv_free, None
    return tv_free, Limits(mean, seed, v.max_diverged)


def validation_terms(problem: Problem):
    """Jitted ``(theta, seeds, tv_free, params, scenario) -> (total (K,), chattering (K, 4),
    chattering_seed (K, S, 4), diverged (K,))`` of the K sets ``theta`` on the validation
    rollout, forward only (``diverged``: the number of seeds each set diverges on)."""

    def f(theta, seeds, tv_free, params, scenario):
        sim = problem.val_sim
        t = objective(problem, params, scenario, theta, seeds, sim=sim, tv_free=tv_free)[1]
        c = t["chattering_seed"]
        return t["total"], jnp.mean(c, 1), c, t["diverged"]

    return jax.jit(f)


def feasible_loss(total, chattering, chattering_seed, diverged, limits: Limits | None):
    """(K,) validation loss: ``total`` where it is finite and, with ``limits``, every
    input's seed-mean ``chattering`` (K, 4) is within ``limits.mean``, every seed's
    ``chattering_seed`` (K, S, 4) within ``limits.seed``, and the number of diverged
    validation seeds ``diverged`` (K,) at most ``limits.diverged``; inf elsewhere (never
    picked)."""
    total = np.asarray(total, np.float64)
    ok = np.isfinite(total)
    if limits is not None and limits.mean is not None:
        ok &= np.all(np.asarray(chattering, np.float64) <= limits.mean, 1)
    if limits is not None and limits.seed is not None:
        ok &= np.all(np.asarray(chattering_seed, np.float64) <= limits.seed, (1, 2))
    if limits is not None and limits.diverged is not None:
        ok &= np.asarray(diverged) <= limits.diverged
    return np.where(ok, total, np.inf)


def columns(space) -> tuple[str, ...]:
    return (
        "iteration",
        "start",
        *TERMS,
        "total",
        "grad_norm",
        "skipped",
        "diverged",
        "val_total",
        "median_total",
        *STEP_COLUMNS,
        *space.names,
    )


#: history columns: the line-search multiplier taken per input channel (1 without one)
STEP_COLUMNS = ("step_u1", "step_u2", "step_u3", "step_u4")


def line_search(
    problem: Problem, params, scenario, theta, upd, seeds, alphas, per_channel, tv_free=None
):
    """``(theta_next (K, n), multiplier (K, 4))``: the best of ``theta + a * upd`` over the
    multipliers ``alphas`` (A,) on ``seeds``, by total loss or, ``per_channel``, per input
    channel (each entry moves by its channel's best multiplier). Forward only. ``tv_free``:
    the :func:`~jaxquad.tune.problem.chattering_allowance` of ``seeds`` if known."""
    K, n = theta.shape
    a = jnp.asarray(alphas, theta.dtype)
    cand = problem.space.clip(theta[:, None] + a[None, :, None] * upd[:, None])  # (K, A, n)
    flat = cand.reshape(K * len(alphas), n)
    _, t = objective(problem, params, scenario, flat, seeds, True, tv_free=tv_free)
    if per_channel:
        score = t["channels"].reshape(K, len(alphas), 4)
    else:
        score = jnp.repeat(t["total"].reshape(K, len(alphas), 1), 4, -1)
    pick = jnp.argmin(jnp.where(jnp.isfinite(score), score, jnp.inf), 1)  # (K, 4)
    idx = pick[:, entry_channels(problem.space.entries)]  # (K, n)
    return jnp.take_along_axis(cand, idx[:, None, :], 1)[:, 0], a[pick]


def build(problem: Problem, opt: optax.GradientTransformation, ocfg=None):
    """Jitted ``step(theta, opt_state, lr_mult, seeds, params, scenario)`` and
    ``validate`` (:func:`validation_terms`); ``ocfg`` (the optimizer section) switches on
    the line search."""
    alphas = tuple(ocfg.line_search) if ocfg is not None else ()

    def step(theta, opt_state, lr_mult, seeds, params, scenario):
        tv_free = chattering_allowance(problem, params, scenario, seeds)  # once per step
        (_, terms), g = jax.value_and_grad(
            lambda th: objective(problem, params, scenario, th, seeds, tv_free=tv_free),
            has_aux=True,
        )(theta)
        gnorm = jax.vmap(_norm)(g)
        upd, opt_state = jax.vmap(opt.update)(g, opt_state, theta)
        upd = lr_mult[:, None].astype(theta.dtype) * upd
        if alphas:
            args = (params, scenario, theta, upd, seeds, alphas, ocfg.per_channel, tv_free)
            theta, mult = line_search(problem, *args)
        else:
            theta, mult = problem.space.clip(theta + upd), jnp.ones((theta.shape[0], 4))
        return theta, opt_state, terms, gnorm, mult

    return jax.jit(step), validation_terms(problem)


def run_gradient(
    cfg, problem: Problem, out: Path, resume: bool = False, progress=None, on_rows=None
):
    """Run the optax loop; returns a :class:`TuneResult`. ``out/checkpoint.npz`` is written
    every ``optimizer.checkpoint_every`` iterations (and read first if ``resume``);
    ``on_rows(columns, rows)`` is called after each checkpoint (to write history.csv).
    ``out=None``: no checkpoints."""
    opt = make_optimizer(cfg.optimizer)
    if resume and out is not None and (out / CHECKPOINT).exists():  # theta from the checkpoint
        theta0 = np.zeros((cfg.starts.count, problem.space.size))  # shapes only
        lr_mult, timings = lr_multipliers(cfg), []
    else:
        theta0, lr_mult, timings = initial_thetas(cfg, problem)
    dt = problem.dtype
    theta = jnp.asarray(theta0, dt)
    opt_state = jax.vmap(opt.init)(theta)
    lr_mult = jnp.asarray(lr_mult, dt)
    K = theta.shape[0]
    cols = columns(problem.space)
    best_theta, best_val, val_latest = np.asarray(theta), np.full(K, np.inf), np.full(K, np.inf)
    rows: list[np.ndarray] = []
    # every validated iterate with a finite feasible loss: the stress screen's candidates
    cands = dict(theta=np.zeros((0, problem.space.size)), val=np.zeros(0), start=np.zeros(0, int))
    it0 = 0
    ckpt = out / CHECKPOINT if out is not None else None
    if resume and ckpt is not None and ckpt.exists():
        z = np.load(ckpt)
        it0 = int(z["iteration"])
        theta = jnp.asarray(z["theta"])
        leaves, tdef = jax.tree.flatten(opt_state)
        saved = [jnp.asarray(z[f"opt_{i}"]) for i in range(len(leaves))]
        opt_state = jax.tree.unflatten(tdef, saved)
        best_theta, best_val, val_latest = z["best_theta"], z["best_val"], z["val_latest"]
        rows = list(z["rows"])
        if "cand_theta" in z:
            cands = dict(theta=z["cand_theta"], val=z["cand_val"], start=z["cand_start"])
    step, validate = build(problem, opt, cfg.optimizer)
    p, sc = problem.params, problem.scenario
    vs = jnp.asarray(val_seeds(cfg))
    t0 = time.perf_counter()
    step = step.lower(theta, opt_state, lr_mult, jnp.asarray(train_seeds(cfg, 0)), p, sc).compile()
    tv_val, limit = validation_reference(cfg, problem)
    validate = validate.lower(theta, vs, tv_val, p, sc).compile()
    timings.append((-1, time.perf_counter() - t0))

    def do_validate(theta):
        nonlocal best_theta, best_val, val_latest
        val_latest = feasible_loss(*validate(theta, vs, tv_val, p, sc), limit)
        better = np.isfinite(val_latest) & (val_latest < best_val)
        best_val = np.where(better, val_latest, best_val)
        best_theta = np.where(better[:, None], np.asarray(theta), best_theta)
        ok = np.flatnonzero(np.isfinite(val_latest))
        cands["theta"] = np.concatenate([cands["theta"], np.asarray(theta, np.float64)[ok]])
        cands["val"] = np.concatenate([cands["val"], val_latest[ok]])
        cands["start"] = np.concatenate([cands["start"], ok])

    n_it = cfg.optimizer.iterations
    for it in range(it0, n_it):
        t1 = time.perf_counter()
        if it % cfg.validation.every == 0:
            do_validate(theta)
        b = int(np.argmin(np.where(np.isfinite(val_latest), val_latest, np.inf)))
        theta_b = np.asarray(theta[b], np.float64)
        theta, opt_state, terms, gnorm, mult = step(
            theta, opt_state, lr_mult, jnp.asarray(train_seeds(cfg, it)), p, sc
        )
        terms = {k: np.asarray(v, np.float64) for k, v in terms.items()}
        skipped = np.asarray(opt_state.total_notfinite, np.float64)
        row = [it, b, *(terms[t][b] for t in TERMS), terms["total"][b], float(gnorm[b])]
        row += [skipped[b], terms["diverged"][b], val_latest[b], np.median(terms["total"])]
        row += list(np.asarray(mult[b], np.float64))
        row += list(np.exp(np.clip(theta_b, problem.space.log_lo, problem.space.log_hi)))
        rows.append(np.asarray(row, np.float64))
        timings.append((it, time.perf_counter() - t1))
        if progress is not None:
            progress(it, n_it, terms["total"][b], val_latest[b])
        if ckpt is not None and ((it + 1) % cfg.optimizer.checkpoint_every == 0 or it + 1 == n_it):
            leaves = jax.tree.leaves(opt_state)
            atomic_savez(
                ckpt,
                iteration=np.asarray(it + 1),
                theta=np.asarray(theta),
                best_theta=best_theta,
                best_val=best_val,
                val_latest=val_latest,
                rows=np.stack(rows),
                cand_theta=cands["theta"],
                cand_val=cands["val"],
                cand_start=cands["start"],
                **{f"opt_{i}": np.asarray(a) for i, a in enumerate(leaves)},
            )
            if on_rows is not None:
                on_rows(cols, np.stack(rows))
    do_validate(theta)  # the final iterate competes too
    k, info = int(np.argmin(best_val)), None
    if stress.enabled(cfg):  # the best candidate that passes the screen
        t1 = time.perf_counter()
        i, info = stress.screen(cfg, problem, cands["theta"], cands["val"])
        timings.append((-3, time.perf_counter() - t1))
        k, theta_k = (int(cands["start"][i]), cands["theta"][i]) if i >= 0 else (-1, None)
    else:
        k, theta_k = (k, best_theta[k]) if np.isfinite(best_val[k]) else (-1, None)
    if k < 0:  # no iterate validated finite (within the limits, through the screen): the base
        theta_k = problem.space.to_log(problem.params.gains)
    return TuneResult(
        np.asarray(theta_k, np.float64),
        k,
        best_val,
        cols,
        np.stack(rows) if rows else np.zeros((0, len(cols))),
        timings,
        info,
    )
