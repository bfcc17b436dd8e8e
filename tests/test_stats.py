"""``jaxquad.stats`` against independent references: the bootstrap of the report's summaries
against sorting every resample (brute force), the paired bootstrap of ``heldout.json``
against a loop over explicit resamples of the same draws with a hand-written percentile,
the Wilson interval in closed form, the inverted-CDF quantile and the ECDF by counting; and
the module a floor (numpy and the standard library only)."""

import ast
import math
import sys
from pathlib import Path
from statistics import NormalDist

import numpy as np
import pytest

from jaxquad import stats

Z95 = NormalDist().inv_cdf(0.975)


def _percentile(values, q):
    """numpy's default (linear) quantile, by hand: ``s[j] + g (s[j+1] - s[j])`` at the
    0-based position ``h = (B - 1) q`` of the sorted values."""
    s = sorted(values)
    h = (len(s) - 1) * q
    j = math.floor(h)
    return s[j] if j + 1 == len(s) else s[j] + (h - j) * (s[j + 1] - s[j])


# --- the report's bootstrap ----------------------------------------------------------------


@pytest.mark.parametrize("n", [37, 128, 255])  # the cumulative counts fit int8 / need int16
def test_bootstrap_matches_brute_force(n):
    rng = np.random.default_rng(3)
    v = np.round(rng.lognormal(size=n), 2)  # ties, as metrics of healthy runs can have
    B, level = 300, 0.9
    got = stats.describe(v, stats.bootstrap_counts(v.size, B, 11), level)
    idx = np.random.default_rng(11).integers(0, v.size, size=(B, v.size))
    brute = {"mean": [], "median": [], "p95": [], "p99": []}
    for row in idx:
        s = v[row]
        brute["mean"].append(s.mean())
        for k, q in stats.QUANTILES.items():
            brute[k].append(np.quantile(s, q, method="inverted_cdf"))
    a = (1 - level) / 2
    for k, b in brute.items():
        np.testing.assert_allclose(got["ci"][k], np.quantile(b, [a, 1 - a]), rtol=1e-12, err_msg=k)
    assert got["median"] == np.quantile(v, 0.5, method="inverted_cdf")
    assert got["p99"] == np.sort(v)[math.ceil(0.99 * v.size) - 1] and got["worst"] == v.max()
    assert stats.describe(np.array([]), None)["mean"] is None


def test_bootstrap_counts_are_the_resamples():
    n, B = 19, 50
    counts = stats.bootstrap_counts(n, B, 4)
    idx = np.random.default_rng(4).integers(0, n, size=(B, n))
    assert counts.shape == (n, B) and counts.dtype == np.uint8
    for b, row in enumerate(idx):
        assert [int(c) for c in counts[:, b]] == [list(row).count(i) for i in range(n)]


def test_divergence_wilson_closed_form():
    d = np.zeros(40, bool)
    d[[3, 7, 8]] = True
    t = np.where(d, [1.0 + i for i in range(40)], np.inf)
    got = stats.divergence(d, t, 0.95)
    n, k, z = 40, 3, 1.959963984540054
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    np.testing.assert_allclose(got["ci"], [c - h, c + h], rtol=1e-12)
    assert (got["diverged"], got["t_first"], got["t_median"]) == (3, 4.0, 8.0)
    lo, hi = stats.divergence(np.zeros(10, bool), np.full(10, np.inf))["ci"]
    assert abs(lo) < 1e-12 and math.isclose(hi, z * z / (10 + z * z))


# --- Wilson --------------------------------------------------------------------------------


def test_wilson_interval():
    lo, hi = stats.wilson(np.array([0, 5, 10]), np.array([10, 10, 10]))
    np.testing.assert_allclose(lo, [0.0, 0.236593, 0.722467], atol=1e-6)
    np.testing.assert_allclose(hi, [0.277533, 0.763407, 1.0], atol=1e-6)


@pytest.mark.parametrize("n", [1, 7, 40, 4096])
def test_wilson_closed_form_at_the_edges(n):
    """k = 0: [0, z^2 / (n + z^2)]; k = n: [n / (n + z^2), 1] (default z: the 95 % one)."""
    lo, hi = stats.wilson(np.array([0, n]), np.array([n, n]))
    z2 = Z95 * Z95
    assert abs(lo[0]) < 1e-15 and math.isclose(hi[0], z2 / (n + z2), rel_tol=1e-13)
    assert math.isclose(lo[1], n / (n + z2), rel_tol=1e-13)
    assert math.isclose(hi[1], 1.0, rel_tol=1e-15) and hi[1] <= 1.0  # 1 - ulp at n = 4096


@pytest.mark.parametrize("z", [1.0, Z95, 2.5758293035489])
def test_wilson_bounds_are_the_score_roots(z):
    """Inside (0, 1) both bounds solve n (k/n - p)^2 = z^2 p (1 - p), one below k/n, one
    above."""
    n = np.array([12, 40, 40, 1000])
    k = np.array([1, 3, 20, 999])
    lo, hi = stats.wilson(k, n, z)
    ph = k / n
    for p in (lo, hi):
        np.testing.assert_allclose(n * (ph - p) ** 2, z * z * p * (1 - p), rtol=1e-10)
    assert np.all(lo < ph) and np.all(ph < hi)


# --- the paired bootstrap ------------------------------------------------------------------


def test_paired_bootstrap_matches_explicit_resamples():
    """Two consecutive calls on one generator: each the percentile interval of the statistic
    recomputed on its resamples (the generator's next (B, n) draw), by a plain loop."""
    n, B, level = 23, 400, 0.9
    gen = np.random.default_rng(8)
    x, y = gen.lognormal(size=n), gen.lognormal(size=n)

    def ratio(i):  # a paired statistic: the same seeds of both sets
        return 1 - np.sqrt(x[i].mean() / y[i].mean())

    rng = np.random.default_rng(5)
    got = [stats.paired_bootstrap(ratio, n, B, level, rng) for _ in range(2)]
    ref = np.random.default_rng(5)
    a = (1 - level) / 2
    for interval, bad in got:
        boots = []
        for row in ref.integers(0, n, size=(B, n)):
            sx = sum(float(x[j]) for j in row)
            sy = sum(float(y[j]) for j in row)
            boots.append(1 - math.sqrt(sx / sy))
        assert bad == 0
        assert interval == pytest.approx(
            [_percentile(boots, a), _percentile(boots, 1 - a)], rel=1e-12, abs=1e-15
        )
    assert got[0][0] != got[1][0]  # the second call drew new resamples


def test_paired_bootstrap_counts_nonfinite_resamples_and_gives_nan():
    """A statistic that is inf on the resamples drawing seed 0 and NaN on those drawing
    seed 1: the interval is [nan, nan] and the count that of such resamples, exactly."""
    n, B = 10, 300
    v = np.arange(1.0, n + 1)
    v[0], v[1] = np.inf, np.nan

    def mean(i):
        return v[i].sum() / i.size

    interval, bad = stats.paired_bootstrap(mean, n, B, 0.95, np.random.default_rng(2))
    idx = np.random.default_rng(2).integers(0, n, size=(B, n))
    expected = sum(1 for row in idx if 0 in row or 1 in row)
    assert 0 < expected < B  # some finite resamples: they do not rescue the interval
    assert bad == expected
    assert len(interval) == 2 and all(math.isnan(c) for c in interval)


def test_paired_bootstrap_one_nonfinite_resample_is_enough():
    n, B = 6, 200
    idx = np.random.default_rng(1).integers(0, n, size=(B, n))
    target = tuple(idx[137])  # exactly one resample (index 137) is NaN
    assert sum(tuple(r) == target for r in idx) == 1

    def stat(i):
        return float("nan") if tuple(i) == target else float(i.sum())

    interval, bad = stats.paired_bootstrap(stat, n, B, 0.95, np.random.default_rng(1))
    assert bad == 1 and all(math.isnan(c) for c in interval)


# --- two sets on the same seeds ------------------------------------------------------------


@pytest.mark.parametrize("n", [41, 300])
def test_paired_difference_matches_explicit_resamples(n):
    """Every interval of :func:`stats.paired_difference` against a loop over the explicit
    resamples (``default_rng(seed).integers(0, n, (B, n))``, the rows of
    :func:`stats.bootstrap_counts`): the same seeds of both sets in each resample, the
    statistic of each set sorted by hand, the difference, numpy's percentile. The win rate
    and the point differences by counting."""
    gen = np.random.default_rng(7)
    a = np.round(gen.lognormal(size=n), 2)
    b = np.round(a * gen.lognormal(-0.2, 0.3, size=n), 2)  # paired: b follows a
    b[:3] = a[:3]  # ties
    B, level, seed = 250, 0.9, 13
    got = stats.paired_difference(a, b, stats.bootstrap_counts(n, B, seed), level)

    def inv_cdf(v, q):  # the smallest sorted value whose rank reaches ceil(q n)
        s = sorted(v)
        return s[max(1, math.ceil(q * len(s) - 1e-9)) - 1]

    boots = {k: [] for k in ("mean", "median", "p95", "p99")}
    wins = []
    for row in np.random.default_rng(seed).integers(0, n, size=(B, n)):
        ra, rb = [float(a[i]) for i in row], [float(b[i]) for i in row]
        boots["mean"].append(sum(rb) / n - sum(ra) / n)
        for k, q in stats.QUANTILES.items():
            boots[k].append(inv_cdf(rb, q) - inv_cdf(ra, q))
        pairs = zip(ra, rb, strict=True)
        wins.append(sum(1.0 if y < x else 0.5 if y == x else 0.0 for x, y in pairs) / n)
    lo, hi = (1 - level) / 2, (1 + level) / 2
    for k, v in boots.items():
        assert got["ci"][k] == pytest.approx(
            [_percentile(v, lo), _percentile(v, hi)], rel=1e-9, abs=1e-12
        ), k
    assert got["win"]["ci"] == pytest.approx([_percentile(wins, lo), _percentile(wins, hi)])
    assert got["diff"]["mean"] == pytest.approx(b.mean() - a.mean(), rel=1e-12)
    assert got["diff"]["p95"] == inv_cdf(b, 0.95) - inv_cdf(a, 0.95)
    assert got["diff"]["worst"] == b.max() - a.max()
    assert got["rel_pct"]["median"] == pytest.approx(
        100 * (inv_cdf(b, 0.5) - inv_cdf(a, 0.5)) / inv_cdf(a, 0.5)
    )
    w = got["win"]
    assert (w["wins"], w["ties"], w["losses"]) == (
        int((b < a).sum()),
        int((b == a).sum()),
        int((b > a).sum()),
    )
    assert w["rate"] == pytest.approx((w["wins"] + w["ties"] / 2) / n)
    # the paired interval is far narrower than the marginal ones suggest
    ca = stats.describe(a, stats.bootstrap_counts(n, B, seed), level)["ci"]["mean"]
    assert got["ci"]["mean"][1] - got["ci"]["mean"][0] < 0.8 * (ca[1] - ca[0])
    empty = stats.paired_difference(np.array([]), np.array([]), None)
    assert empty["n"] == 0 and empty["diff"]["mean"] is None and empty["win"] is None


def test_paired_difference_reuses_the_sets_resamples():
    """With the bootstrap statistics of both sets given, the same numbers as without."""
    gen = np.random.default_rng(2)
    a, b = gen.lognormal(size=64), gen.lognormal(size=64)
    counts = stats.bootstrap_counts(64, 120, 5)
    boots = (stats.bootstrap_stats(a, counts), stats.bootstrap_stats(b, counts))
    assert stats.paired_difference(a, b, counts, boots=boots) == stats.paired_difference(
        a, b, counts
    )
    assert stats.describe(a, counts, boots=boots[0]) == stats.describe(a, counts)


def _newcombe_unpaired(k1, k2, n, z=Z95):
    """Newcombe's hybrid score interval for p2 - p1 from the two Wilson intervals, by hand
    (no correlation: phi = 0)."""
    (l1, l2), (u1, u2) = stats.wilson(np.array([k1, k2]), np.array([n, n]), z)
    p1, p2 = k1 / n, k2 / n
    d = p2 - p1
    return [d - math.hypot(p2 - l2, u1 - p1), d + math.hypot(u2 - p2, p1 - l1)]


def test_paired_rate_difference_table_and_uncorrelated_case():
    da = np.zeros(200, bool)
    db = np.zeros(200, bool)
    da[:10] = True  # a diverged on 10, b on 5 of those and 5 others, ad = bc: phi = 0
    db[5:10] = db[10:15] = True
    r = stats.paired_rate_difference(da, db)
    assert (r["both"], r["only_a"], r["only_b"], r["neither"]) == (5, 5, 5, 185)
    assert r["diff"] == 0.0
    # phi = (5 * 185 - 25) / sqrt(10 * 190 * 10 * 190) != 0 here: a correlated table
    phi = (5 * 185 - 25) / math.sqrt(10 * 190 * 10 * 190)
    (l1, l2), (u1, u2) = stats.wilson(np.array([10, 10]), np.array([200, 200]))
    p = 10 / 200
    w = math.sqrt((p - l1) ** 2 - 2 * phi * (p - l1) * (u1 - p) + (u1 - p) ** 2)
    assert r["ci"] == pytest.approx([-w, w], rel=1e-12)
    # a table with ad = bc (phi = 0): the unpaired hybrid score interval
    da, db = np.zeros(100, bool), np.zeros(100, bool)
    da[:20] = db[:4] = db[20:36] = True  # both 4, only a 16, only b 16, neither 64
    r = stats.paired_rate_difference(da, db)
    assert (r["both"], r["only_a"], r["only_b"], r["neither"]) == (4, 16, 16, 64)
    assert r["ci"] == pytest.approx(_newcombe_unpaired(20, 20, 100), rel=1e-12)
    # no divergence at all: a two-sided interval around 0 (a bootstrap would give [0, 0])
    r = stats.paired_rate_difference(np.zeros(4096, bool), np.zeros(4096, bool))
    lo, hi = r["ci"]
    assert r["diff"] == 0 and lo < 0 < hi and hi == pytest.approx(-lo)
    assert hi == pytest.approx(Z95**2 / (4096 + Z95**2), rel=1e-12)


def test_paired_rate_difference_covers():
    """Coverage of the 95 % interval on correlated paired flags (p_a = 0.06, p_b = 0.10,
    400 seeds, 1500 replicates): within 2.5 points of 95 %; each side misses 1-5 %."""
    rng = np.random.default_rng(0)
    n, reps = 400, 1500
    u = rng.random((reps, n))
    v = rng.random((reps, n))
    da = u < 0.06
    db = np.where(rng.random((reps, n)) < 0.7, u < 0.10, v < 0.10)  # correlated with a
    truth = 0.10 - 0.06
    low = high = 0
    for i in range(reps):
        lo, hi = stats.paired_rate_difference(da[i], db[i])["ci"]
        low += truth < lo
        high += truth > hi
    cover = 1 - (low + high) / reps
    assert abs(cover - 0.95) < 0.025, (cover, low, high)
    assert 0.005 < low / reps < 0.05 and 0.005 < high / reps < 0.05


# --- quantile and ECDF ---------------------------------------------------------------------


def test_quantile_is_an_observed_value():
    v = np.random.default_rng(0).normal(size=37)
    s = sorted(v)
    for q in (0.01, 0.2, 0.5, 0.9, 0.95, 0.99, 1.0):
        assert stats.quantile(v, q) == s[math.ceil(q * v.size) - 1], q
    np.testing.assert_array_equal(stats.quantile(v, [0.5, 0.99]), [s[18], s[36]])


def test_ecdf_counts():
    v = np.random.default_rng(1).exponential(size=29).astype(np.float32)
    x, f = stats.ecdf(v)
    assert x.dtype == np.float64 and list(x) == sorted(float(a) for a in v)
    assert [float(a) for a in f] == [sum(1 for b in v if b <= a) / v.size for a in x]
    for q in (0.05, 0.5, 0.97):  # the quantile: the first value where F_n reaches q
        assert stats.quantile(v.astype(np.float64), q) == x[np.argmax(f >= q)]
    x, f = stats.ecdf([])
    assert x.size == 0 and f.size == 0


# --- a floor module ------------------------------------------------------------------------


def test_imports_only_numpy_and_the_standard_library():
    tree = ast.parse(Path(stats.__file__).read_text())
    roots = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, "no relative import"
            roots.add(node.module.split(".")[0])
    assert "numpy" in roots
    assert roots - {"numpy"} <= set(sys.stdlib_module_names), roots
