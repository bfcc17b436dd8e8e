"""Statistics of the Monte Carlo: per-metric summaries with bootstrap confidence intervals,
divergence rates with Wilson intervals (:func:`jaxquad.sweep.outputs.wilson`).

Quantiles use the inverted-CDF definition (``numpy.quantile(..., method="inverted_cdf")``:
the smallest observed value ``x`` with ``F_n(x) >= q``), so every statistic but the mean is
an observed seed's value. The bootstrap is the percentile bootstrap over seeds, drawn once
per controller with ``numpy.random.default_rng(rng_seed).integers(0, n, (B, n))`` (the same
resamples for every metric, reproducible), and computed without materialising the
resamples: resample ``b`` picks seed ``i`` ``counts[i, b]`` times, so its mean is
``v @ counts[:, b] / n`` and its q-quantile the smallest sorted value whose cumulative count
reaches ``ceil(q n)`` -- the same numbers as sorting each resample (tested against that
brute force).
"""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np

from jaxquad.sweep.outputs import wilson

__all__ = ["QUANTILES", "bootstrap_counts", "describe", "divergence"]

#: the quantiles of every summary: median, P95, P99
QUANTILES = {"median": 0.5, "p95": 0.95, "p99": 0.99}


def bootstrap_counts(n: int, n_boot: int, rng_seed: int) -> np.ndarray:
    """(n, B) multiplicities of the n seeds in ``B`` bootstrap resamples, one row per seed,
    in the narrowest unsigned integer type that holds them (``uint8`` in practice: a seed
    is drawn about ln n / ln ln n times at most)."""
    idx = np.random.default_rng(rng_seed).integers(0, n, size=(n_boot, n))
    flat = (idx * n_boot + np.arange(n_boot)[:, None]).ravel()
    counts = np.bincount(flat, minlength=n_boot * n).reshape(n, n_boot)
    return counts.astype(np.min_scalar_type(counts.max(initial=0)))


def _rank(q: float, n: int) -> int:
    """1-based rank of the inverted-CDF q-quantile of n values."""
    return max(1, math.ceil(q * n - 1e-9))


def describe(v: np.ndarray, counts: np.ndarray | None, ci: float = 0.95) -> dict:
    """``n``, ``mean``, ``median``, ``p95``, ``p99``, ``worst`` (the max) of ``v`` and, with
    bootstrap ``counts`` (n, B), ``ci`` = ``{stat: [lo, hi]}`` for mean and the quantiles
    (percentile bootstrap at level ``ci``). ``None`` for every statistic of an empty ``v``."""
    v = np.asarray(v, np.float64)
    n = v.size
    if n == 0:
        nothing = dict.fromkeys(["mean", *QUANTILES, "worst"])
        return dict(n=0, **nothing, ci={k: None for k in ["mean", *QUANTILES]})
    out = dict(n=n, mean=float(v.mean()))
    out.update({k: float(np.quantile(v, q, method="inverted_cdf")) for k, q in QUANTILES.items()})
    out["worst"] = float(v.max())
    if counts is None:
        return out
    boots = {"mean": v @ counts.astype(np.float64) / n}
    order = np.argsort(v, kind="stable")
    vs = v[order]
    # cumulative counts over the sorted seeds, a row at a time (each a vector over the B
    # resamples: 4x faster than numpy's cumsum along either axis); a column sums to n, so
    # a signed type that holds -(n + 1) holds it
    cum = counts[order].astype(np.min_scalar_type(-(n + 1)))
    for i in range(1, n):
        np.add(cum[i - 1], cum[i], out=cum[i])
    for k, q in QUANTILES.items():
        # the first sorted seed whose cumulative count reaches the rank (cum is nondecreasing)
        boots[k] = vs[np.count_nonzero(cum < _rank(q, n), axis=0)]
    a = (1 - ci) / 2
    out["ci"] = {k: [float(x) for x in np.quantile(b, [a, 1 - a])] for k, b in boots.items()}
    return out


def divergence(diverged: np.ndarray, t_diverged: np.ndarray, ci: float = 0.95) -> dict:
    """Diverged count, rate and its Wilson interval at level ``ci``, the divergence times."""
    d = np.asarray(diverged, bool)
    n, k = d.size, int(d.sum())
    z = NormalDist().inv_cdf(0.5 + ci / 2)
    lo, hi = wilson(np.asarray(k), np.asarray(n), z)
    t = np.asarray(t_diverged, np.float64)[d]
    return dict(
        n=n,
        diverged=k,
        rate=k / n,
        ci=[float(lo), float(hi)],
        t_first=float(t.min()) if k else None,
        t_median=float(np.quantile(t, 0.5, method="inverted_cdf")) if k else None,
    )
