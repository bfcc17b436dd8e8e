"""The project's statistics, in one place: per-metric summaries with bootstrap confidence
intervals and divergence rates with Wilson intervals (``jaxquad report``), the Wilson
interval of ``summary.csv`` (``jaxquad sweep``) and the paired bootstrap of the tuner's
``heldout.json`` (``jaxquad tune``). A floor module: it imports numpy and the standard
library only, nothing of jaxquad, so every layer may use it.

Quantiles of a sample (:func:`quantile`, the summaries of :func:`describe`) use the
inverted-CDF definition (``numpy.quantile(..., method="inverted_cdf")``: the smallest
observed value ``x`` with ``F_n(x) >= q``, ``F_n`` as :func:`ecdf` gives it), so every
statistic but the mean is an observed seed's value. The bootstrap is the percentile
bootstrap over seeds, its interval at level ``c`` the ``(1 - c) / 2`` and ``(1 + c) / 2``
quantiles of the resampled statistics with numpy's default (linear) interpolation.

:func:`describe` draws the resamples once per controller with
``numpy.random.default_rng(rng_seed).integers(0, n, (B, n))`` (:func:`bootstrap_counts`:
the same resamples for every metric, reproducible), and computes them without materialising
the resamples: resample ``b`` picks seed ``i`` ``counts[i, b]`` times, so its mean is
``v @ counts[:, b] / n`` and its q-quantile the smallest sorted value whose cumulative count
reaches ``ceil(q n)`` -- the same numbers as sorting each resample (tested against that
brute force).

:func:`paired_bootstrap` resamples seed indices ``rng.integers(0, n, (B, n))`` from the
caller's generator (so consecutive calls draw consecutive resamples) and evaluates a
statistic of the indices, which pairs the sets compared on the same seeds. A resample whose
statistic is not finite is counted and makes the interval ``[nan, nan]``: never dropped,
never a silently narrowed interval.

:func:`wilson` is the Wilson score interval of a binomial proportion ``k / n``, clipped to
[0, 1] (for ``k = 0`` it is ``[0, z^2 / (n + z^2)]``).

Two sets compared on the same seeds (``jaxquad report`` with several gain sets or both
controllers): :func:`paired_difference` bootstraps the difference of their means and
quantiles over the seeds with one set of :func:`bootstrap_counts` for both (a resample
draws the same seeds of each set, so the interval is that of the paired difference, much
narrower than two marginal intervals suggest), and the per-seed win rate (the fraction of
seeds where the compared set is lower, ties counted half) with its bootstrap interval;
:func:`paired_rate_difference` is the difference of two divergence rates on the same seeds
with Newcombe's hybrid score interval for paired proportions (Newcombe 1998, Stat. Med.
17:2635, method 10: Wilson intervals of both rates combined with the phi correlation of
the 2x2 table), which stays informative at 0 / 4096 where a bootstrap collapses to [0, 0].
"""

from __future__ import annotations

import math
from collections.abc import Callable
from statistics import NormalDist

import numpy as np

__all__ = [
    "QUANTILES",
    "bootstrap_counts",
    "bootstrap_stats",
    "describe",
    "divergence",
    "ecdf",
    "paired_bootstrap",
    "paired_difference",
    "paired_rate_difference",
    "quantile",
    "wilson",
]

#: the quantiles of every summary: median, P95, P99
QUANTILES = {"median": 0.5, "p95": 0.95, "p99": 0.99}

_Z95 = 1.959963984540054


def quantile(v, q):
    """Inverted-CDF ``q``-quantile(s) of ``v``: the smallest observed value ``x`` with
    ``F_n(x) >= q`` (an observed value, never an interpolation)."""
    return np.quantile(v, q, method="inverted_cdf")


def ecdf(v) -> tuple[np.ndarray, np.ndarray]:
    """The empirical CDF of ``v``: its values sorted (float64) and ``F_n`` at each,
    ``arange(1, n + 1) / n`` (empty arrays for an empty ``v``)."""
    x = np.sort(np.asarray(v, np.float64))
    return x, np.arange(1, x.size + 1) / x.size


def wilson(k: np.ndarray, n: np.ndarray, z: float = _Z95) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval of a binomial proportion ``k / n`` (default 95 %)."""
    k, n = np.asarray(k, float), np.asarray(n, float)
    p = k / n
    denom = 1 + z**2 / n
    center = (p + z**2 / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return np.clip(center - half, 0, 1), np.clip(center + half, 0, 1)


def paired_bootstrap(
    stat: Callable[[np.ndarray], float],
    n: int,
    n_boot: int,
    level: float,
    rng: np.random.Generator,
) -> tuple[list[float], int]:
    """Percentile interval at ``level`` of ``stat(idx)`` over ``n_boot`` paired resamples
    ``idx`` of ``n`` seeds (the rows of ``rng.integers(0, n, size=(n_boot, n))``), and the
    number of resamples whose statistic was not finite (never silently dropped: the
    interval is then ``[nan, nan]``)."""
    idx = rng.integers(0, n, size=(n_boot, n))
    boots = np.array([stat(i) for i in idx])
    bad = int(np.sum(~np.isfinite(boots)))
    if bad:
        return [float("nan"), float("nan")], bad
    a = (1 - level) / 2
    return [float(np.quantile(boots, a)), float(np.quantile(boots, 1 - a))], 0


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


def bootstrap_stats(v: np.ndarray, counts: np.ndarray) -> dict[str, np.ndarray]:
    """The mean and the :data:`QUANTILES` of every bootstrap resample of ``v`` (n,) given by
    ``counts`` (n, B) (:func:`bootstrap_counts`): ``{stat: (B,)}``, computed without
    materialising the resamples (module docstring)."""
    v = np.asarray(v, np.float64)
    n = v.size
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
    return boots


def _interval(b: np.ndarray, ci: float) -> list[float]:
    a = (1 - ci) / 2
    return [float(x) for x in np.quantile(b, [a, 1 - a])]


def describe(
    v: np.ndarray, counts: np.ndarray | None, ci: float = 0.95, boots: dict | None = None
) -> dict:
    """``n``, ``mean``, ``median``, ``p95``, ``p99``, ``worst`` (the max) of ``v`` and, with
    bootstrap ``counts`` (n, B), ``ci`` = ``{stat: [lo, hi]}`` for mean and the quantiles
    (percentile bootstrap at level ``ci``). ``None`` for every statistic of an empty ``v``.
    ``boots``: :func:`bootstrap_stats` of ``v`` and ``counts`` if already computed."""
    v = np.asarray(v, np.float64)
    n = v.size
    if n == 0:
        nothing = dict.fromkeys(["mean", *QUANTILES, "worst"])
        return dict(n=0, **nothing, ci={k: None for k in ["mean", *QUANTILES]})
    out = dict(n=n, mean=float(v.mean()))
    out.update({k: float(quantile(v, q)) for k, q in QUANTILES.items()})
    out["worst"] = float(v.max())
    if counts is None:
        return out
    boots = bootstrap_stats(v, counts) if boots is None else boots
    out["ci"] = {k: _interval(b, ci) for k, b in boots.items()}
    return out


def paired_difference(
    a: np.ndarray,
    b: np.ndarray,
    counts: np.ndarray | None,
    ci: float = 0.95,
    boots: tuple[dict, dict] | None = None,
) -> dict:
    """Set ``b`` against set ``a`` on the same seeds (``a[i]``, ``b[i]``: seed ``i``'s value
    of each, (n,) both; lower is better).

    Returns ``n``; ``diff[stat]`` = stat(b) - stat(a) for mean, the :data:`QUANTILES` and
    ``worst``; ``rel_pct[stat]`` = 100 x that difference / stat(a) (``None`` where stat(a)
    is 0); with ``counts`` (n, B), ``ci[stat]`` (mean and quantiles): the percentile
    interval of the difference over paired resamples (resample ``j`` takes seed ``i``
    ``counts[i, j]`` times in *both* sets); and ``win``: ``wins`` (seeds with b < a),
    ``ties``, ``losses``, ``rate`` = (wins + ties / 2) / n and, with ``counts``, its
    bootstrap interval ``ci``. ``boots``: :func:`bootstrap_stats` of ``a`` and ``b`` with
    ``counts`` if already computed. Every statistic ``None`` for n = 0."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    n = a.size
    names = ["mean", *QUANTILES, "worst"]
    if n == 0:
        return dict(n=0, diff=dict.fromkeys(names), rel_pct=dict.fromkeys(names), win=None)
    da, db = describe(a, None), describe(b, None)
    diff = {k: db[k] - da[k] for k in names}
    rel = {k: (100 * diff[k] / da[k] if da[k] != 0 else None) for k in names}
    better = np.where(b < a, 1.0, np.where(b == a, 0.5, 0.0))
    wins, ties = int(np.sum(b < a)), int(np.sum(b == a))
    win = dict(wins=wins, ties=ties, losses=n - wins - ties, rate=float(better.mean()))
    out = dict(n=n, diff=diff, rel_pct=rel, win=win)
    if counts is None:
        return out
    if boots is None:
        boots = bootstrap_stats(a, counts), bootstrap_stats(b, counts)
    ba, bb = boots
    out["ci"] = {k: _interval(bb[k] - ba[k], ci) for k in ba}
    win["ci"] = _interval(better @ counts.astype(np.float64) / n, ci)
    return out


def paired_rate_difference(da: np.ndarray, db: np.ndarray, ci: float = 0.95) -> dict:
    """The divergence rate of set ``b`` minus that of set ``a`` on the same seeds (``da``,
    ``db``: (n,) bool flags), with Newcombe's hybrid score interval for paired proportions
    (method 10 of Newcombe 1998): ``diff``, ``ci``, and the 2x2 table ``both``,
    ``only_a``, ``only_b``, ``neither``."""
    da, db = np.asarray(da, bool), np.asarray(db, bool)
    n = da.size
    both, only_a = int(np.sum(da & db)), int(np.sum(da & ~db))
    only_b, neither = int(np.sum(~da & db)), int(np.sum(~da & ~db))
    z = NormalDist().inv_cdf(0.5 + ci / 2)
    pa, pb = (both + only_a) / n, (both + only_b) / n
    (la, lb), (ua, ub) = wilson(np.array([both + only_a, both + only_b]), np.array([n, n]), z)
    margins = (both + only_a) * (only_b + neither) * (both + only_b) * (only_a + neither)
    phi = (both * neither - only_a * only_b) / math.sqrt(margins) if margins else 0.0
    # theta = pb - pa: its lower limit combines pb's lower and pa's upper distance
    lo = math.sqrt(max((pb - lb) ** 2 - 2 * phi * (pb - lb) * (ua - pa) + (ua - pa) ** 2, 0))
    hi = math.sqrt(max((ub - pb) ** 2 - 2 * phi * (ub - pb) * (pa - la) + (pa - la) ** 2, 0))
    d = pb - pa
    return dict(
        n=n, diff=d, ci=[max(d - lo, -1.0), min(d + hi, 1.0)],
        both=both, only_a=only_a, only_b=only_b, neither=neither,
    )  # fmt: skip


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
        t_median=float(quantile(t, 0.5)) if k else None,
    )
