"""Random search (``method = "random"``, and ``starts.init = "random"``'s initialiser): gain
sets log-uniform in a box around the base, evaluated forward on the training seeds of
iteration 0, the best few re-ranked on validation."""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxquad.tune.loop import TuneResult, columns, train_seeds, val_seeds
from jaxquad.tune.loss import TERMS
from jaxquad.tune.problem import Problem, objective

__all__ = ["Ranking", "rank_random", "run_random"]


class Ranking(NamedTuple):
    thetas: np.ndarray  # (n_sets, n) the base (row 0) and the samples, log-gains
    totals: np.ndarray  # (n_sets,) training loss (inf where not finite)
    rows: list  # history rows: the best-so-far set after each chunk
    timings: list  # (chunk, seconds), -1 = compilation


def rank_random(cfg, problem: Problem, progress=None) -> Ranking:
    """Sample ``random.samples`` sets (plus the base, row 0) log-uniform in ``random.box`` x
    base, score them on ``train_seeds(cfg, 0)`` in chunks of ``random.chunk`` (one compiled
    program). The rng is ``cfg.seed``: the same config gives the same sets."""
    r, space = cfg.random, problem.space
    base = space.to_log(problem.params.gains)
    rng = np.random.default_rng(cfg.seed)
    lo, hi = np.log(r.box)
    thetas = base + rng.uniform(lo, hi, size=(r.samples, space.size))
    thetas = np.clip(np.concatenate([base[None], thetas]), space.log_lo, space.log_hi)
    n = len(thetas)
    pad = -(-n // r.chunk) * r.chunk
    thetas_p = np.concatenate([thetas, np.repeat(thetas[-1:], pad - n, 0)])
    p, sc = problem.params, problem.scenario
    f = jax.jit(lambda th, s, p, sc: objective(problem, p, sc, th, s)[1])
    seeds = jnp.asarray(train_seeds(cfg, 0))
    t0 = time.perf_counter()
    x0 = jnp.asarray(thetas_p[: r.chunk], problem.dtype)
    f = f.lower(x0, seeds, p, sc).compile()
    timings = [(-1, time.perf_counter() - t0)]
    rows, totals, all_terms = [], [], []
    for c in range(0, pad, r.chunk):
        t1 = time.perf_counter()
        terms = f(jnp.asarray(thetas_p[c : c + r.chunk], problem.dtype), seeds, p, sc)
        terms = {k: np.asarray(v, np.float64) for k, v in terms.items()}
        all_terms.append(terms)
        totals.append(np.where(np.isfinite(terms["total"]), terms["total"], np.inf))
        tot = np.concatenate(totals)[:n]
        b = int(np.argmin(tot))
        bt = {k: np.concatenate([a[k] for a in all_terms])[b] for k in terms}
        row = [c // r.chunk, b, *(bt[t] for t in TERMS), bt["total"], 0.0, 0.0]
        row += [bt["diverged"], np.nan, np.median(tot), *np.exp(thetas[b])]
        rows.append(np.asarray(row, np.float64))
        timings.append((c // r.chunk, time.perf_counter() - t1))
        if progress is not None:
            progress(c // r.chunk, pad // r.chunk, bt["total"], np.nan)
    return Ranking(thetas, np.concatenate(totals)[:n], rows, timings)


def run_random(cfg, problem: Problem, progress=None) -> TuneResult:
    """Random search: keep the ``starts.count`` best sets of :func:`rank_random` on the
    training seeds, return the best of those on validation. One history row per chunk: the
    best-so-far set's terms (``grad_norm`` = 0)."""
    rk = rank_random(cfg, problem, progress)
    r, thetas = cfg.random, rk.thetas
    p, sc = problem.params, problem.scenario
    top = np.argsort(rk.totals, kind="stable")[: min(cfg.starts.count, r.chunk)]
    vt = np.concatenate([thetas[top], np.repeat(thetas[top[-1:]], r.chunk, 0)])[: r.chunk]
    fv = jax.jit(lambda th, s, p, sc: objective(problem, p, sc, th, s)[1]["total"])
    val = np.asarray(fv(jnp.asarray(vt, problem.dtype), jnp.asarray(val_seeds(cfg)), p, sc))
    val = np.where(np.isfinite(val[: len(top)]), val[: len(top)], np.inf)
    k = int(np.argmin(val))
    cols = columns(problem.space)
    return TuneResult(thetas[top[k]], int(top[k]), val, cols, np.stack(rk.rows), rk.timings)
