"""IT2 Gaussian membership functions and grid firing intervals (Eq. 2) against NumPy."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import TOL

from jaxquad.fuzzy import (
    IT2Gaussian,
    firing_interval,
    firing_type1,
    gaussian,
    grid_product,
    it2_gaussian,
    it2_gaussian_uncertain_mean,
    it2_gaussian_uncertain_std,
)

#: grades of every set at every x: x (K,), sets (n,) -> lower, upper (K, n)
_mf = jax.jit(jax.vmap(it2_gaussian, in_axes=(0, None)))

# four general sets (uncertain mean and std), incl. a point mean and a point-free std interval
SETS = dict(
    mean_lo=[-1.0, 0.0, 0.5, 2.0],
    mean_hi=[-0.5, 0.0, 1.5, 2.0],
    sigma_lo=[0.25, 0.5, 0.3, 0.75],
    sigma_hi=[0.5, 0.5, 0.6, 1.0],
)
X = np.linspace(-6.0, 8.0, 281)


def _sets(dtype, **kw):
    return IT2Gaussian(*(jnp.asarray(kw.get(k, v), dtype) for k, v in SETS.items()))


def _np(a):
    return np.asarray(a, np.float64)


def np_gauss(x, m, s):
    return np.exp(-0.5 * ((x - m) / s) ** 2)


def np_it2(x, m1, m2, s1, s2):
    """Closed form of the FOU envelope of {N(m, s): m in [m1, m2], s in [s1, s2]}."""
    x = np.asarray(x, np.float64)[:, None]
    m1, m2, s1, s2 = (np.asarray(a, np.float64)[None, :] for a in (m1, m2, s1, s2))
    upper = np.where(x < m1, np_gauss(x, m1, s2), np.where(x > m2, np_gauss(x, m2, s2), 1.0))
    lower = np.where(x <= (m1 + m2) / 2, np_gauss(x, m2, s1), np_gauss(x, m1, s1))
    return lower, upper


def test_gaussian_vs_numpy(dtype):
    x = np.linspace(-3, 3, 61)
    got = _np(gaussian(jnp.asarray(x, dtype), jnp.asarray(0.5, dtype), jnp.asarray(0.7, dtype)))
    xd = x.astype(np.dtype(dtype)).astype(np.float64)
    m, s = (np.float64(np.dtype(dtype).type(v)) for v in (0.5, 0.7))
    np.testing.assert_allclose(got, np_gauss(xd, m, s), **TOL[dtype])
    assert gaussian(jnp.asarray(0.5, dtype), jnp.asarray(0.5, dtype), 0.7) == 1.0


def test_it2_vs_numpy_formula(dtype):
    p = _sets(dtype)
    x = X.astype(np.dtype(dtype))
    lo, up = (_np(a) for a in _mf(jnp.asarray(x), p))
    ref_lo, ref_up = np_it2(x.astype(np.float64), *(_np(f) for f in p))
    np.testing.assert_allclose(lo, ref_lo, **TOL[dtype])
    np.testing.assert_allclose(up, ref_up, **TOL[dtype])


def test_it2_is_the_envelope_of_its_gaussians():
    """Lower / upper equal the min / max over a grid of admissible (mean, sigma), which holds
    the extreme points (interval ends and the clipped x for the upper mean)."""
    p = _sets(jnp.float64)
    lo, up = (_np(a) for a in _mf(jnp.asarray(X), p))
    m1, m2, s1, s2 = (_np(f) for f in p)
    for k in range(len(m1)):
        means = np.linspace(m1[k], m2[k], 41)
        g_min = np.full_like(X, np.inf)
        g_max = np.zeros_like(X)
        for s in np.linspace(s1[k], s2[k], 7):
            grid = np_gauss(X[:, None], means[None, :], s)  # (K, 41)
            g_min = np.minimum(g_min, grid.min(1))
            g_max = np.maximum(g_max, grid.max(1))
            g_max = np.maximum(g_max, np_gauss(X, np.clip(X, m1[k], m2[k]), s))  # nearest mean
        np.testing.assert_allclose(lo[:, k], g_min, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(up[:, k], g_max, rtol=1e-12, atol=1e-300)


def test_lower_le_upper_everywhere(dtype):
    rng = np.random.default_rng(0)
    n = 8
    m1 = rng.uniform(-2, 2, n)
    m2 = m1 + rng.uniform(0, 1.5, n) * (rng.random(n) > 0.25)
    s1 = rng.uniform(0.1, 1, n)
    s2 = s1 + rng.uniform(0, 1, n) * (rng.random(n) > 0.25)
    p = IT2Gaussian(*(jnp.asarray(a, dtype) for a in (m1, m2, s1, s2)))
    x = np.concatenate([X, m1, m2, (m1 + m2) / 2, [-1e3, 1e3]])
    lo, up = (_np(a) for a in _mf(jnp.asarray(x, dtype), p))
    assert np.all(lo <= up)
    assert np.all((lo >= 0) & (up <= 1))
    assert np.all(np.isfinite(lo) & np.isfinite(up))


@pytest.mark.optimized  # two programs bit for bit (1 ulp apart at -O0)
def test_uncertain_mean_upper_is_one_on_the_interval(dtype):
    lo_m, hi_m = [-1.0, 0.25, 2.0], [0.5, 0.25, 3.0]  # the middle set has a point mean
    p = IT2Gaussian.uncertain_mean(lo_m, hi_m, 0.4, dtype=dtype)
    assert p.sigma_lo.dtype == dtype and p.sigma_lo.shape == (3,)
    for k in range(3):
        inside = np.linspace(lo_m[k], hi_m[k], 33).astype(np.dtype(dtype))
        assert inside[0] == lo_m[k] and inside[-1] == hi_m[k]
        _, up = _mf(jnp.asarray(inside), p)
        np.testing.assert_array_equal(_np(up)[:, k], 1.0)  # exactly 1, endpoints included
        outside = np.array([lo_m[k] - 0.05, hi_m[k] + 0.05], np.dtype(dtype))
        _, up = _mf(jnp.asarray(outside), p)
        assert np.all(_np(up)[:, k] < 1.0)
    # a point mean: both grades are exactly 1 there
    lo, up = it2_gaussian(jnp.asarray(0.25, dtype), p)
    assert float(lo[1]) == 1.0 and float(up[1]) == 1.0
    # wrapper == general form, values == formula
    x = jnp.asarray(X, dtype)
    a = jax.vmap(it2_gaussian_uncertain_mean, in_axes=(0, None, None, None))(
        x, p.mean_lo, p.mean_hi, p.sigma_lo
    )
    b = _mf(x, p)
    for u, v in zip(a, b, strict=True):
        np.testing.assert_array_equal(_np(u), _np(v))
    ref = np_it2(_np(x), lo_m, hi_m, [0.4] * 3, [0.4] * 3)
    for u, r in zip(b, ref, strict=True):
        np.testing.assert_allclose(_np(u), r, rtol=TOL[dtype]["rtol"], atol=10 * TOL[dtype]["atol"])


def test_uncertain_mean_lower_switches_at_the_midpoint():
    p = IT2Gaussian.uncertain_mean([0.0], [1.0], 0.5, dtype=jnp.float64)
    x = np.array([0.25, 0.5, 0.75])
    lo, _ = _mf(jnp.asarray(x), p)
    # left of / at the midpoint the far mean is 1, right of it 0: symmetric values
    np.testing.assert_allclose(_np(lo)[:, 0], np_gauss(np.array([0.25, 0.5, 0.25]), 1.0, 0.5))


def test_uncertain_std_matches_two_gaussians(dtype):
    c, s1, s2 = [-1.0, 0.0, 1.5], 0.3, [0.5, 0.6, 0.9]
    p = IT2Gaussian.uncertain_std(c, s1, s2, dtype=dtype)
    assert all(f.dtype == dtype and f.shape == (3,) for f in p)
    np.testing.assert_array_equal(_np(p.mean_lo), _np(p.mean_hi))
    x = X.astype(np.dtype(dtype))
    lo, up = (_np(a) for a in _mf(jnp.asarray(x), p))
    cd = np.asarray(c, np.dtype(dtype)).astype(np.float64)
    s1d = np.float64(np.dtype(dtype).type(s1))
    s2d = np.asarray(s2, np.dtype(dtype)).astype(np.float64)
    xd = x.astype(np.float64)[:, None]
    np.testing.assert_allclose(lo, np_gauss(xd, cd, s1d), **TOL[dtype])
    np.testing.assert_allclose(up, np_gauss(xd, cd, s2d), **TOL[dtype])
    # the wrapper
    a = jax.vmap(it2_gaussian_uncertain_std, in_axes=(0, None, None, None))(
        jnp.asarray(x), p.mean_lo, p.sigma_lo, p.sigma_hi
    )
    np.testing.assert_allclose(_np(a[0]), lo, **TOL[dtype])
    np.testing.assert_allclose(_np(a[1]), up, **TOL[dtype])


def test_membership_gradients_finite():
    p = _sets(jnp.float64)

    def total(x, p):
        lo, up = it2_gaussian(x, p)
        return jnp.sum(lo) + jnp.sum(up)

    # at the means, inside the mean interval, at the midpoint and at the interval ends
    xs = jnp.asarray([-1.0, -0.75, -0.5, 0.0, 1.0, 1.5, 2.0])
    gx, gp = jax.jit(jax.vmap(jax.grad(total, argnums=(0, 1)), in_axes=(0, None)))(xs, p)
    assert np.all(np.isfinite(_np(gx)))
    assert all(np.all(np.isfinite(_np(g))) for g in gp)


# ------------------------------------------------------------------------------------------
# grid rule bases


def test_grid_product_is_row_major():
    a, b, c = np.array([2.0, 3.0]), np.array([5.0, 7.0, 11.0]), np.array([13.0, 17.0])
    got = _np(grid_product([jnp.asarray(a), jnp.asarray(b)]))
    ref = [a[i] * b[j] for i in range(2) for j in range(3)]  # first input slowest
    np.testing.assert_array_equal(got, ref)
    got = _np(grid_product([jnp.asarray(v) for v in (a, b, c)]))
    ref = [a[i] * b[j] * c[k] for i in range(2) for j in range(3) for k in range(2)]
    np.testing.assert_array_equal(got, ref)
    np.testing.assert_array_equal(_np(grid_product([jnp.asarray(b)])), b)


@pytest.mark.parametrize("n_inputs", [2, 3])
def test_firing_interval_vs_loops(n_inputs, dtype):
    sets = [
        IT2Gaussian.uncertain_mean([-1.0, 0.0, 1.0], [-0.5, 0.25, 1.5], 0.6, dtype=dtype),
        IT2Gaussian.uncertain_std([-2.0, 2.0], 0.5, 1.0, dtype=dtype),
        IT2Gaussian(
            *(jnp.asarray(v, dtype) for v in ([0.0, 1.0], [0.5, 1.0], [0.3, 0.4], [0.6, 0.4]))
        ),
    ][:n_inputs]
    x = np.array([0.3, -1.2, 0.7])[:n_inputs]
    wl, wu = (_np(a) for a in jax.jit(firing_interval)(jnp.asarray(x, dtype), sets))
    grades = [np_it2(x[i : i + 1], *(_np(f) for f in s)) for i, s in enumerate(sets)]
    ref_l, ref_u = [], []
    for idx in itertools.product(*(range(len(s.mean_lo)) for s in sets)):  # first slowest
        ref_l.append(np.prod([grades[i][0][0, j] for i, j in enumerate(idx)]))
        ref_u.append(np.prod([grades[i][1][0, j] for i, j in enumerate(idx)]))
    np.testing.assert_allclose(wl, ref_l, **TOL[dtype])
    np.testing.assert_allclose(wu, ref_u, **TOL[dtype])
    assert np.all(wl <= wu)
    # explicit double loop on the first two inputs, rule j = i0 * n1 + i1
    n1 = len(sets[1].mean_lo)
    if n_inputs == 2:
        for i0 in range(3):
            for i1 in range(n1):
                assert wu[i0 * n1 + i1] == pytest.approx(
                    grades[0][1][0, i0] * grades[1][1][0, i1], rel=TOL[dtype]["rtol"]
                )


def test_firing_type1_vs_loops(dtype):
    centers = [np.array([-1.0, 0.0, 1.0]), np.array([-0.5, 0.5])]
    sigmas = [np.array([0.5, 0.5, 0.5]), np.array([0.3, 0.7])]
    x = np.array([0.2, -0.1])
    w = _np(
        firing_type1(
            jnp.asarray(x, dtype),
            [jnp.asarray(c, dtype) for c in centers],
            [jnp.asarray(s, dtype) for s in sigmas],
        )
    )
    ref = [
        np_gauss(x[0], centers[0][i], sigmas[0][i]) * np_gauss(x[1], centers[1][j], sigmas[1][j])
        for i in range(3)
        for j in range(2)
    ]
    np.testing.assert_allclose(w, ref, **TOL[dtype])
