"""Random search (``method = "random"``, and ``starts.init = "random"``'s initialiser): gain
sets log-uniform in a box around the base, evaluated forward on the training seeds of
iteration 0, the best few re-ranked on validation.

``random.compose``: the closed loop is nearly separable by input channel (z by u1; phi and y
by u2; theta and x by u3; psi by u4), so the search also scores every set per channel
(:func:`~jaxquad.tune.loss.channel_losses`) and adds one composed set: each channel's gains
from the set that was best for that channel. It is evaluated like the others (the coupling
through thrust and yaw is in its score), and ranked with them."""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxquad.tune import stress
from jaxquad.tune.loop import (
    TuneResult,
    columns,
    feasible_loss,
    train_seeds,
    val_seeds,
    validation_reference,
    validation_terms,
)
from jaxquad.tune.loss import TERMS, entry_channels
from jaxquad.tune.problem import Problem, chattering_allowance, objective, search_problem

__all__ = ["Ranking", "compose", "rank_random", "run_random"]


class Ranking(NamedTuple):
    thetas: np.ndarray  # (n_sets, n) the base (row 0) and the samples, log-gains
    totals: np.ndarray  # (n_sets,) training loss (inf where not finite)
    rows: list  # history rows: the best-so-far set after each chunk
    timings: list  # (chunk, seconds), -1 = compilation


def rank_random(cfg, problem: Problem, progress=None) -> Ranking:
    """Sample ``random.samples`` sets (plus the base, row 0) log-uniform in ``random.box`` x
    base, score them on ``train_seeds(cfg, 0)`` in chunks of ``random.chunk`` (one compiled
    program) by the loss of ``random.loss`` (``[loss]`` if not set). The rng is
    ``cfg.seed``: the same config gives the same sets. With ``random.compose`` the composed
    set (module docstring) follows. With ``random.rounds`` = R > 1, rounds k = 1..R-1
    sample ``random.samples`` more sets around the best set so far (multipliers in
    ``box ** (shrink ** k)``), each followed by a composed set over every set so far."""
    r, space = cfg.random, problem.space
    problem = search_problem(cfg, problem)  # random.loss, if set
    base = space.to_log(problem.params.gains)
    rng = np.random.default_rng(cfg.seed)
    lo, hi = np.log(r.box)
    first = base + rng.uniform(lo, hi, size=(r.samples, space.size))
    first = np.clip(np.concatenate([base[None], first]), space.log_lo, space.log_hi)
    p, sc = problem.params, problem.scenario
    f = jax.jit(lambda th, s, tv, p, sc: objective(problem, p, sc, th, s, r.compose, tv_free=tv)[1])
    seeds = jnp.asarray(train_seeds(cfg, 0))
    t0 = time.perf_counter()
    tv = jax.jit(lambda s, p, sc: chattering_allowance(problem, p, sc, s))(seeds, p, sc)
    x0 = jnp.asarray(_pad(first[: r.chunk], r.chunk), problem.dtype)
    f = f.lower(x0, seeds, tv, p, sc).compile()
    timings = [(-1, time.perf_counter() - t0)]
    rows, totals, all_terms = [], [], []
    thetas = np.zeros((0, space.size))
    per_round = -(-r.samples // r.chunk)
    n_chunks = -(-(r.samples + 1) // r.chunk) + (r.rounds - 1) * per_round + r.rounds * r.compose

    def score(c, x, real):
        """Score chunk ``c`` (rows ``x``, the first ``real`` of them not padding)."""
        t1 = time.perf_counter()
        terms = f(jnp.asarray(x, problem.dtype), seeds, tv, p, sc)  # one allowance for all
        terms = {k: np.asarray(v, np.float64)[:real] for k, v in terms.items()}
        all_terms.append(terms)
        totals.append(np.where(np.isfinite(terms["total"]), terms["total"], np.inf))
        tot = np.concatenate(totals)
        b = int(np.argmin(tot))
        bt = {k: np.concatenate([a[k] for a in all_terms])[b] for k in terms}
        row = [c, b, *(bt[t] for t in TERMS), bt["total"], 0.0, 0.0]
        row += [bt["diverged"], np.nan, np.median(tot), *[1.0] * 4, *np.exp(thetas[b])]
        rows.append(np.asarray(row, np.float64))
        timings.append((c, time.perf_counter() - t1))
        if progress is not None:
            progress(c, n_chunks, bt["total"], np.nan)

    def score_sets(new):
        nonlocal thetas
        thetas = np.concatenate([thetas, new])
        for c in range(0, len(new), r.chunk):
            x = new[c : c + r.chunk]
            score(len(rows), _pad(x, r.chunk), len(x))

    score_sets(first)
    for k in range(1, r.rounds + 1):
        if r.compose:
            ch = np.concatenate([a["channels"] for a in all_terms])
            score_sets(compose(thetas, ch, space.entries)[None])
        if k < r.rounds:
            centre = thetas[int(np.argmin(np.concatenate(totals)))]
            shrunk = np.log(r.box) * r.shrink**k
            new = centre + rng.uniform(shrunk[0], shrunk[1], size=(r.samples, space.size))
            score_sets(np.clip(new, space.log_lo, space.log_hi))
    return Ranking(thetas, np.concatenate(totals), rows, timings)


def _pad(x: np.ndarray, size: int) -> np.ndarray:
    """``x`` (m, n) with its last row repeated to ``size`` rows (one compiled shape)."""
    return np.concatenate([x, np.repeat(x[-1:], size - len(x), 0)])


def compose(thetas: np.ndarray, channel_loss: np.ndarray, entries) -> np.ndarray:
    """(n,): entry j of the set whose channel loss is lowest on the channel of entry j's
    axis (:data:`~jaxquad.tune.loss.CHANNEL_OF_AXIS`). ``thetas`` (N, n), ``channel_loss``
    (N, 4) (non-finite: never picked), ``entries`` the (field, axis) of each column."""
    best = np.argmin(np.where(np.isfinite(channel_loss), channel_loss, np.inf), 0)
    return thetas[best[entry_channels(entries)], np.arange(thetas.shape[1])]


def run_random(cfg, problem: Problem, progress=None) -> TuneResult:
    """Random search: keep the ``starts.count`` best sets of :func:`rank_random` on the
    training seeds, return the best of those on validation. One history row per chunk: the
    best-so-far set's terms (``grad_norm`` = 0)."""
    rk = rank_random(cfg, problem, progress)
    r, thetas = cfg.random, rk.thetas
    p, sc = problem.params, problem.scenario
    top = np.argsort(rk.totals, kind="stable")[: min(cfg.starts.count, r.chunk)]
    vt = thetas[top]  # its own compiled program (the validation rollout): no padding
    tv_val, limit = validation_reference(cfg, problem)
    fv = validation_terms(problem)
    vals = fv(jnp.asarray(vt, problem.dtype), jnp.asarray(val_seeds(cfg)), tv_val, p, sc)
    val = feasible_loss(*vals, limit)
    k = int(top[np.argmin(val)]) if np.isfinite(val).any() else 0  # 0: the base gains
    info = None
    if stress.enabled(cfg):  # the best re-ranked set that passes the screen
        t1 = time.perf_counter()
        i, info = stress.screen(cfg, problem, vt, val)
        rk.timings.append((-3, time.perf_counter() - t1))
        k = int(top[i]) if i >= 0 else 0
    cols = columns(problem.space)
    return TuneResult(thetas[k], k, val, cols, np.stack(rk.rows), rk.timings, info)
