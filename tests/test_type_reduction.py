"""Center-of-sets type reduction (Eqs. 3-4) against independent references.

The reference for the exact methods is brute force in NumPy float64: the optimum of a
linear-fractional function over the weight box ``[w_lower, w_upper]`` sits at a vertex, so
``y_l`` / ``y_r`` are the min / max of ``sum(theta w) / sum(w)`` over all 2^M vertices (vertices
with ``sum(w) == 0`` excluded; none left means "does not fire": ``y_l = y_r = 0``).

Jitted functions are cached per method and the shapes are fixed per test, so XLA compiles each
(method, shape, dtype) once.
"""

from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import TOL
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads

from jaxquad.fuzzy import METHODS, type_reduce, type_reduce_basis, weighted_average_basis

#: methods that must reach the exact KM optimum
EXACT = ("exact", "exact_onehot", "exact_sort", "km")


def test_method_list_is_classified():
    # a new method must be added to EXACT (brute-force tested) or handled explicitly here
    assert set(METHODS) == set(EXACT) | {"nie_tan"}
    with pytest.raises(ValueError):
        type_reduce(jnp.zeros(2), jnp.zeros(2), jnp.zeros(2), jnp.ones(2), method="nope")


# ------------------------------------------------------------------------------------------
# references (NumPy, float64)


@functools.cache
def _vertices(m: int) -> np.ndarray:
    return np.array(list(itertools.product((False, True), repeat=m)), dtype=bool)


def brute_force(tl, tr, wl, wu):
    """Exact ``(y_l, y_r)`` by enumerating every vertex of the weight box; inputs (N, M)."""
    tl, tr, wl, wu = (np.asarray(a, np.float64) for a in (tl, tr, wl, wu))
    V = _vertices(tl.shape[-1])
    W = np.where(V[None], wu[:, None, :], wl[:, None, :])  # (N, 2^M, M)
    den = W.sum(-1)
    ok = den > 0
    safe = np.where(ok, den, 1.0)
    yl = np.where(ok, np.einsum("nvm,nm->nv", W, tl) / safe, np.inf).min(-1)
    yr = np.where(ok, np.einsum("nvm,nm->nv", W, tr) / safe, -np.inf).max(-1)
    fires = ok.any(-1)
    return np.where(fires, yl, 0.0), np.where(fires, yr, 0.0)


def weighted_average(theta, w):
    w = np.asarray(w, np.float64)
    return (np.asarray(theta, np.float64) * w).sum(-1) / w.sum(-1)


# ------------------------------------------------------------------------------------------
# cached jitted callables


@functools.cache
def _reducer(method: str):
    """jit of (theta_l, theta_r, w_lower, w_upper) -> (y_l, y_r, xi_l, xi_r), leading axes ok."""

    def f(tl, tr, wl, wu):
        yl, yr = type_reduce(tl, tr, wl, wu, method)
        xl, xr = type_reduce_basis(tl, tr, wl, wu, method)
        return yl, yr, xl, xr

    return jax.jit(f)


@functools.cache
def _grads(method: str):
    """Batched reverse- and forward-mode derivatives of y_l + 2 y_r w.r.t. all four inputs."""

    def scalar(tl, tr, wl, wu):
        yl, yr = type_reduce(tl, tr, wl, wu, method)
        return yl + 2.0 * yr

    rev = jax.vmap(jax.grad(scalar, argnums=(0, 1, 2, 3)))
    fwd = jax.vmap(jax.jacfwd(scalar, argnums=(0, 1, 2, 3)))
    return jax.jit(lambda *a: (rev(*a), fwd(*a)))


def run(method, *args, dtype=jnp.float64):
    """Call the method with inputs cast to dtype; return float64 NumPy outputs."""
    out = _reducer(method)(*(jnp.asarray(a, dtype) for a in args))
    return tuple(np.asarray(o, np.float64) for o in out)


# ------------------------------------------------------------------------------------------
# random rule bases with edge features mixed in


def random_cases(rng: np.random.Generator, n: int, m: int):
    """(N, M) float64 rule bases: ties, zero/equal strengths, point consequents, inactive rules."""
    tl = rng.normal(size=(n, m)) * rng.choice([0.1, 1.0, 10.0], size=(n, 1))
    ties = rng.random((n, 1)) < 0.3  # consequents from a coarse grid -> duplicates
    tl = np.where(ties, np.round(tl * 2) / 2, tl)
    gap = rng.uniform(0, 2, (n, m)) * (rng.random((n, m)) > 0.2)  # some point consequents
    tr = tl + gap
    wl = rng.uniform(0, 1, (n, m)) * (rng.random((n, m)) > 0.25)  # some zero lower strengths
    fou = rng.uniform(0, 1, (n, m)) * (rng.random((n, m)) > 0.15)  # some type-1 rules
    wu = wl + fou
    off = rng.random((n, m)) < 0.1  # rules that do not fire at all
    wl, wu = np.where(off, 0.0, wl), np.where(off, 0.0, wu)
    return tl, tr, wl, wu


def assert_basis_ok(xi, fires, atol):
    """xi >= 0 and sums to 1 where the rule base fires, all zero where it does not."""
    assert np.all(xi >= -atol)
    np.testing.assert_allclose(xi.sum(-1), np.where(fires, 1.0, 0.0), atol=atol)


def optimal_bases(theta, wl, wu, maximize, tol):
    """Normalised vertices ``W / sum(W)`` (K, M) whose ratio is within tol of the optimum."""
    W = np.where(_vertices(theta.shape[-1]), wu, wl)
    den = W.sum(-1)
    W, den = W[den > 0], den[den > 0]
    if not len(W):
        return np.zeros((1, theta.shape[-1]))
    val = W @ theta / den
    best = val.max() if maximize else val.min()
    return W[np.abs(val - best) <= tol] / den[np.abs(val - best) <= tol, None]


def assert_optimal_basis(xi, theta, wl, wu, maximize, tol=1e-9):
    """xi is the normalised weight vector of an optimal vertex of the box."""
    cands = optimal_bases(theta, wl, wu, maximize, tol * (1 + np.abs(theta).max()))
    assert np.abs(cands - xi).max(-1).min() <= 1e-9, (xi, cands)


@pytest.mark.parametrize("m", range(1, 13))
@pytest.mark.parametrize("method", EXACT)
def test_brute_force(method, m):
    rng = np.random.default_rng(1000 + m)
    n = 32 if m < 10 else 8
    tl, tr, wl, wu = random_cases(rng, n, m)
    yl, yr, xl, xr = run(method, tl, tr, wl, wu)
    rl, rr = brute_force(tl, tr, wl, wu)
    atol = 1e-12 * (1 + np.abs(np.concatenate([tl, tr], -1)).max())
    np.testing.assert_allclose(yl, rl, rtol=0, atol=atol)
    np.testing.assert_allclose(yr, rr, rtol=0, atol=atol)
    fires = wu.sum(-1) > 0
    assert_basis_ok(xl, fires, 1e-12)
    assert_basis_ok(xr, fires, 1e-12)
    # Eq. 4, and the basis is an optimal vertex of the box, normalised
    np.testing.assert_allclose((tl * xl).sum(-1), yl, rtol=0, atol=atol)
    np.testing.assert_allclose((tr * xr).sum(-1), yr, rtol=0, atol=atol)
    for i in range(0, n, 2 if m >= 10 else 1):
        assert_optimal_basis(xl[i], tl[i], wl[i], wu[i], maximize=False)
        assert_optimal_basis(xr[i], tr[i], wl[i], wu[i], maximize=True)


# ------------------------------------------------------------------------------------------
# edge cases (all M = 6, exactly representable in float32 so both dtypes see the same data)

M_EDGE = 6
_T = np.array([-1.5, -0.5, 0.25, 0.75, 1.25, 2.0])

EDGE_CASES = {
    "zero_some_rules": (_T, _T + 0.5, [0.5, 0, 0.25, 0, 0.75, 0], [1, 0, 0.5, 0, 1, 0]),
    "zero_lower_some": (_T, _T + 0.5, [0, 0.5, 0, 0.25, 0, 0.5], [1, 1, 0.5, 0.75, 0.25, 1]),
    "all_lower_zero": (_T, _T + 0.5, [0] * 6, [1, 0.5, 0.25, 1, 0.75, 0.5]),
    "duplicate_consequents": (
        [0.5, 0.5, -1, 0.5, -1, 2],
        [1, 1, 1, 1, 1, 1],
        [0.25, 0.5, 0.25, 0, 0.5, 0.25],
        [1, 0.75, 0.5, 0.5, 1, 0.5],
    ),
    "all_consequents_equal": ([0.75] * 6, [1.25] * 6, [0.25, 0, 0.5, 0.25, 0, 1], [1] * 6),
    "point_consequents": (_T, _T, [0.25, 0.5, 0, 0.75, 0.25, 0.5], [1, 0.75, 0.5, 1, 0.5, 1]),
    "lower_equals_upper": (_T, _T + 0.5, [0.25, 0.5, 0, 0.75, 1, 0.5], None),
    "one_rule_fires": (_T, _T + 0.5, [0, 0, 0.25, 0, 0, 0], [0, 0, 0.5, 0, 0, 0]),
    "one_rule_fires_upper_only": (_T, _T + 0.5, [0] * 6, [0, 0, 0, 0.5, 0, 0]),
    "reversed_order": (_T[::-1], _T[::-1] + 1, [0.5, 0.25, 0, 0.5, 0.75, 0.25], [1] * 6),
    "nothing_fires": (_T, _T + 0.5, [0] * 6, [0] * 6),
}


def _edge_arrays():
    rows = []
    for tl, tr, wl, wu in EDGE_CASES.values():
        wu = wl if wu is None else wu
        rows.append([np.asarray(a, np.float64) for a in (tl, tr, wl, wu)])
    return [np.stack(col) for col in zip(*rows, strict=True)]


EDGE = _edge_arrays()
EDGE_NAMES = list(EDGE_CASES)


@functools.cache
def _edge_results(method, dtype):
    return run(method, *EDGE, dtype=dtype)


@pytest.mark.parametrize("case", EDGE_NAMES)
@pytest.mark.parametrize("method", EXACT)
def test_edge_cases_vs_brute_force(method, case, dtype):
    i = EDGE_NAMES.index(case)
    tl, tr, wl, wu = (a[i : i + 1] for a in EDGE)
    yl, yr, xl, xr = (o[i : i + 1] for o in _edge_results(method, dtype))
    rl, rr = brute_force(tl, tr, wl, wu)
    tol = dict(rtol=TOL[dtype]["rtol"], atol=4 * TOL[dtype]["atol"])
    np.testing.assert_allclose(yl, rl, **tol)
    np.testing.assert_allclose(yr, rr, **tol)
    fires = wu.sum(-1) > 0
    assert_basis_ok(xl, fires, tol["atol"])
    assert_basis_ok(xr, fires, tol["atol"])


def test_edge_case_values_by_hand():
    """A few optima worked out by hand (independent of the brute-force code)."""
    names = EDGE_NAMES
    rl, rr = brute_force(*EDGE)
    yl, yr, _, _ = _edge_results("exact", jnp.float64)
    np.testing.assert_allclose([yl, yr], [rl, rr], atol=1e-12)
    # one rule fires: its consequents
    i = names.index("one_rule_fires")
    assert (yl[i], yr[i]) == pytest.approx((0.25, 0.75))
    i = names.index("one_rule_fires_upper_only")
    assert (yl[i], yr[i]) == pytest.approx((0.75, 1.25))
    # all consequents equal: the interval is the consequent interval
    i = names.index("all_consequents_equal")
    assert (yl[i], yr[i]) == pytest.approx((0.75, 1.25))
    # lower == upper: the type-1 weighted average
    i = names.index("lower_equals_upper")
    w = EDGE[2][i]
    assert yl[i] == pytest.approx(weighted_average(EDGE[0][i], w))
    assert yr[i] == pytest.approx(weighted_average(EDGE[1][i], w))
    # all lower zero: y_l is the smallest consequent among firing rules (others drop to 0)
    i = names.index("all_lower_zero")
    assert yl[i] == pytest.approx(EDGE[0][i][EDGE[3][i] > 0].min())
    assert yr[i] == pytest.approx(EDGE[1][i][EDGE[3][i] > 0].max())


@pytest.mark.parametrize("method", METHODS)
def test_nothing_fires_convention(method, dtype):
    """All upper strengths zero: y_l = y_r = 0, xi = 0, finite gradients."""
    i = EDGE_NAMES.index("nothing_fires")
    yl, yr, xl, xr = (o[i] for o in _edge_results(method, dtype))
    assert yl == 0.0 and yr == 0.0
    assert np.all(xl == 0.0) and np.all(xr == 0.0)
    args = [jnp.asarray(a[i : i + 1], dtype) for a in EDGE]
    rev, fwd = _grads(method)(*args)
    for g in (*rev, *fwd):
        assert np.all(np.isfinite(np.asarray(g)))
    # y = theta . xi with xi = 0: no sensitivity to the consequents
    assert np.all(np.asarray(rev[0]) == 0) and np.all(np.asarray(rev[1]) == 0)


@pytest.mark.parametrize("method", METHODS)
def test_gradients_finite_at_edge_cases(method):
    args = [jnp.asarray(a) for a in EDGE]
    rev, fwd = _grads(method)(*args)
    for name, g in zip(("theta_l", "theta_r", "w_lower", "w_upper") * 2, (*rev, *fwd)):
        g = np.asarray(g)
        bad = [EDGE_NAMES[k] for k in np.nonzero(~np.isfinite(g).all(-1))[0]]
        assert not bad, (name, bad)
    # reverse and forward mode agree
    for a, b in zip(rev, fwd, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-12)


@pytest.mark.parametrize("method", METHODS)
def test_single_rule(method, dtype):
    tl = np.array([[-0.5], [0.25], [2.0], [1.0]])
    tr = tl + np.array([[0.5], [0.0], [1.0], [0.5]])
    wl = np.array([[0.25], [0.0], [1.0], [0.0]])
    wu = np.array([[0.5], [0.75], [1.0], [0.0]])
    yl, yr, xl, xr = run(method, tl, tr, wl, wu, dtype=dtype)
    np.testing.assert_array_equal(yl, [-0.5, 0.25, 2.0, 0.0])
    np.testing.assert_array_equal(yr, [0.0, 0.25, 3.0, 0.0])
    np.testing.assert_array_equal(xl[:, 0], [1, 1, 1, 0])
    np.testing.assert_array_equal(xr[:, 0], [1, 1, 1, 0])


@pytest.mark.parametrize("method", METHODS)
def test_scale_invariance_tiny_strengths(method, dtype):
    """Scaling every strength by c changes nothing, down to tiny (but normal) strengths.

    Regression: candidate ratios ``sum(theta w) / sum(w)`` were formed from unnormalised
    strengths, so for float32 strengths near 1e-37 the products ``theta * w`` fell into the
    subnormal range (flushed to zero by XLA:CPU) and the wrong candidate won.
    """
    rng = np.random.default_rng(3)
    n, m = 32, 5
    tl = rng.normal(size=(n, m)) * 0.01  # small consequents make theta * w underflow first
    tr = tl + rng.uniform(0, 0.01, (n, m))
    wl = rng.uniform(0.1, 1, (n, m)) * (rng.random((n, m)) > 0.3)
    wu = wl + rng.uniform(0.1, 1, (n, m))
    tl, tr, wl, wu = (a.astype(np.dtype(dtype)).astype(np.float64) for a in (tl, tr, wl, wu))
    rl, rr = brute_force(tl, tr, wl, wu)
    tiny = 1e-36 if dtype == jnp.float32 else 1e-306  # c * w stays a normal number
    rtol = 1e-5 if dtype == jnp.float32 else 1e-12
    for c in (1e6, 1.0, 1e-20, tiny):
        yl, yr, xl, xr = run(method, tl, tr, wl * c, wu * c, dtype=dtype)
        if method in EXACT:
            np.testing.assert_allclose(yl, rl, rtol=rtol, atol=rtol * 0.01)
            np.testing.assert_allclose(yr, rr, rtol=rtol, atol=rtol * 0.01)
        np.testing.assert_allclose(xl.sum(-1), 1.0, rtol=rtol)
        np.testing.assert_allclose(xr.sum(-1), 1.0, rtol=rtol)


# ------------------------------------------------------------------------------------------
# Nie-Tan and the type-1 basis


def test_nie_tan_closed_form(dtype):
    rng = np.random.default_rng(11)
    tl, tr, wl, wu = random_cases(rng, 64, 7)
    wl[0], wu[0] = 0.0, 0.0  # nothing fires
    wl = wl.astype(np.dtype(dtype)).astype(np.float64)  # same inputs in both precisions
    wu = wu.astype(np.dtype(dtype)).astype(np.float64)
    yl, yr, xl, xr = run("nie_tan", tl, tr, wl, wu, dtype=dtype)
    s = (wl + wu).sum(-1, keepdims=True)
    ref = np.divide(wl + wu, s, out=np.zeros_like(wl), where=s > 0)
    np.testing.assert_allclose(xl, ref, **TOL[dtype])
    np.testing.assert_allclose(xr, ref, **TOL[dtype])
    tl32 = tl.astype(np.dtype(dtype)).astype(np.float64)
    tr32 = tr.astype(np.dtype(dtype)).astype(np.float64)
    scale = np.abs(np.concatenate([tl, tr], -1)).max()
    np.testing.assert_allclose(yl, (tl32 * ref).sum(-1), rtol=TOL[dtype]["rtol"], atol=1e-5 * scale)
    np.testing.assert_allclose(yr, (tr32 * ref).sum(-1), rtol=TOL[dtype]["rtol"], atol=1e-5 * scale)


def test_weighted_average_basis(dtype):
    w = np.array([[0.5, 0.0, 1.5, 2.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.25, 0.0]])
    xi = np.asarray(weighted_average_basis(jnp.asarray(w, dtype)), np.float64)
    np.testing.assert_allclose(xi, [[0.125, 0, 0.375, 0.5], [0, 0, 0, 0], [0, 0, 1, 0]])
    g = jax.grad(lambda v: weighted_average_basis(v)[0])(jnp.zeros(4, dtype))
    assert np.all(np.isfinite(np.asarray(g)))


# ------------------------------------------------------------------------------------------
# float32 vs float64


@pytest.mark.parametrize("m", [3, 9])
@pytest.mark.parametrize("method", METHODS)
def test_float32_matches_float64(method, m):
    rng = np.random.default_rng(20 + m)
    tl, tr, wl, wu = (a.astype(np.float32).astype(np.float64) for a in random_cases(rng, 64, m))
    lo = run(method, tl, tr, wl, wu, dtype=jnp.float32)
    hi = run(method, tl, tr, wl, wu, dtype=jnp.float64)
    scale = 1 + np.abs(np.concatenate([tl, tr], -1)).max(-1)
    for k in (0, 1):  # y_l, y_r: 1e-5 relative to the consequent scale
        np.testing.assert_array_less(np.abs(lo[k] - hi[k]), 1e-5 * scale)


# ------------------------------------------------------------------------------------------
# gradients (float64) against central differences, away from ties


def _smooth_case(rng, m):
    """Distinct, well separated consequents and strictly positive strengths and FOUs."""
    tl = np.sort(rng.permutation(m) + rng.uniform(-0.2, 0.2, m))
    tl = rng.permutation(tl)
    tr = tl + rng.uniform(0.3, 1.0, m)
    wl = rng.uniform(0.2, 1.0, m)
    wu = wl + rng.uniform(0.2, 1.0, m)
    return tl, tr, wl, wu


def _switch_margin(tl, tr, wl, wu):
    """Distance of every consequent from the optimum: > 0 means no tie at the solution."""
    rl, rr = brute_force(tl[None], tr[None], wl[None], wu[None])
    return min(np.abs(tl - rl[0]).min(), np.abs(tr - rr[0]).min())


@pytest.mark.parametrize("m", [1, 3, 9])
@pytest.mark.parametrize("method", METHODS)
def test_check_grads(method, m):
    f = jax.jit(functools.partial(type_reduce, method=method))
    rng = np.random.default_rng(100 + m)
    for _ in range(3):
        args = _smooth_case(rng, m)
        if m > 1:
            assert _switch_margin(*args) > 0.05
        check_grads(f, tuple(jnp.asarray(a) for a in args), order=1, modes=("rev", "fwd"))


@pytest.mark.parametrize("method", EXACT)
def test_gradient_values(method):
    """Closed-form derivatives at the optimum (envelope theorem, W the optimal vertex):
    d y_l / d theta_l = xi_l and d y_l / d w_i = (theta_l_i - y_l) / sum(W) for the bound in use.
    """
    rng = np.random.default_rng(5)
    args = [np.stack(c) for c in zip(*(_smooth_case(rng, 7) for _ in range(8)), strict=True)]
    tl, tr, wl, wu = args
    yl, yr, xl, xr = run(method, *args)

    def dl(tl, tr, wl, wu):
        return type_reduce(tl, tr, wl, wu, method)[0]

    def dr(tl, tr, wl, wu):
        return type_reduce(tl, tr, wl, wu, method)[1]

    gl = [np.asarray(g) for g in jax.vmap(jax.grad(dl, argnums=(0, 1, 2, 3)))(*args)]
    gr = [np.asarray(g) for g in jax.vmap(jax.grad(dr, argnums=(0, 1, 2, 3)))(*args)]
    np.testing.assert_allclose(gl[0], xl, atol=1e-12)
    np.testing.assert_allclose(gr[1], xr, atol=1e-12)
    assert np.all(gl[1] == 0) and np.all(gr[0] == 0)
    # y_l: upper strength where theta_l < y_l, lower elsewhere (no ties in these cases)
    up_l = tl < yl[:, None]
    Wl = np.where(up_l, wu, wl)
    d = (tl - yl[:, None]) / Wl.sum(-1, keepdims=True)
    np.testing.assert_allclose(gl[3], np.where(up_l, d, 0), atol=1e-12)
    np.testing.assert_allclose(gl[2], np.where(up_l, 0, d), atol=1e-12)
    # y_r: upper strength where theta_r > y_r
    up_r = tr > yr[:, None]
    Wr = np.where(up_r, wu, wl)
    d = (tr - yr[:, None]) / Wr.sum(-1, keepdims=True)
    np.testing.assert_allclose(gr[3], np.where(up_r, d, 0), atol=1e-12)
    np.testing.assert_allclose(gr[2], np.where(up_r, 0, d), atol=1e-12)


# ------------------------------------------------------------------------------------------
# properties (hypothesis). Rule bases of 1..8 rules are padded to 8 with rules that do not
# fire, so each method compiles once; padding must get zero basis weight.

M_PAD = 8
HYP = settings(max_examples=60, deadline=None)

_val = st.floats(-10, 10, allow_nan=False, allow_infinity=False, width=64)
_unit = st.floats(0, 1, allow_nan=False, allow_infinity=False, width=64)


@st.composite
def rule_bases(draw, fou=True):
    m = draw(st.integers(1, M_PAD))
    tl = np.array(draw(st.lists(_val, min_size=M_PAD, max_size=M_PAD)))
    gap = np.array(draw(st.lists(st.floats(0, 5), min_size=M_PAD, max_size=M_PAD)))
    wl = np.array(draw(st.lists(_unit, min_size=M_PAD, max_size=M_PAD)))
    if fou:
        wu = wl + np.array(draw(st.lists(_unit, min_size=M_PAD, max_size=M_PAD)))
    else:
        wu = wl.copy()
    active = np.arange(M_PAD) < m
    wl, wu = np.where(active, wl, 0.0), np.where(active, wu, 0.0)
    # XLA:CPU flushes subnormals: treat them as zero in the reference too
    tiny = np.finfo(np.float64).tiny
    wl, wu = np.where(wl < tiny, 0.0, wl), np.where(wu < tiny, 0.0, wu)
    return tl, tl + gap, wl, wu


def _scale(tl, tr):
    return 1.0 + np.abs(np.concatenate([tl, tr])).max()


@pytest.mark.parametrize("method", EXACT)
@HYP
@given(case=rule_bases())
def test_prop_interval_and_bounds(method, case):
    tl, tr, wl, wu = case
    yl, yr, xl, xr = run(method, tl, tr, wl, wu)
    eps = 1e-12 * _scale(tl, tr)
    assert yl <= yr + eps
    fires = wu > 0
    if fires.any():
        # bounds over the rules that fire (hence also over all rules)
        assert tl[fires].min() - eps <= yl and yr <= tr[fires].max() + eps
        np.testing.assert_allclose([xl.sum(), xr.sum()], 1.0, atol=1e-12)
    else:
        assert yl == 0 and yr == 0
    assert np.all(xl[~fires] == 0) and np.all(xr[~fires] == 0)
    assert np.all(xl >= 0) and np.all(xr >= 0)
    # Eq. 4
    assert abs(yl - tl @ xl) <= eps and abs(yr - tr @ xr) <= eps
    # optimal: matches brute force
    rl, rr = brute_force(tl[None], tr[None], wl[None], wu[None])
    assert abs(yl - rl[0]) <= eps and abs(yr - rr[0]) <= eps


@pytest.mark.parametrize("method", METHODS)
@HYP
@given(case=rule_bases(fou=False))
def test_prop_zero_fou_is_type1(method, case):
    tl, tr, w, _ = case
    assume(w.sum() > 0)
    yl, yr, xl, xr = run(method, tl, tr, w, w)
    eps = 1e-12 * _scale(tl, tr)
    xi = w / w.sum()
    np.testing.assert_allclose(xl, xi, atol=1e-12)
    np.testing.assert_allclose(xr, xi, atol=1e-12)
    assert abs(yl - weighted_average(tl, w)) <= eps
    assert abs(yr - weighted_average(tr, w)) <= eps


@pytest.mark.parametrize("method", METHODS)
@HYP
@given(case=rule_bases(), perm=st.permutations(range(M_PAD)))
def test_prop_permutation(method, case, perm):
    tl, tr, wl, wu = case
    perm = np.asarray(perm)
    yl, yr, xl, xr = run(method, tl, tr, wl, wu)
    pl, pr, pxl, pxr = run(method, tl[perm], tr[perm], wl[perm], wu[perm])
    eps = 1e-12 * _scale(tl, tr)
    assert abs(pl - yl) <= eps and abs(pr - yr) <= eps
    # the basis is equivariant wherever the optimal vertex is unique; with ties (a consequent
    # equal to y) any optimal vertex is acceptable
    inv = np.argsort(perm)
    if method != "nie_tan":
        for xi, p_xi, th, mx in ((xl, pxl, tl, False), (xr, pxr, tr, True)):
            cands = optimal_bases(th, wl, wu, mx, 1e-9 * _scale(tl, tr))
            assert np.abs(cands - p_xi[inv]).max(-1).min() <= 1e-9
            if np.ptp(cands, axis=0).max() <= 1e-12:
                np.testing.assert_allclose(p_xi[inv], xi, atol=1e-9)
    else:
        np.testing.assert_allclose(pxl[inv], xl, atol=1e-12)
        np.testing.assert_allclose(pxr[inv], xr, atol=1e-12)
