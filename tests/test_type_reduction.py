"""Center-of-sets type reduction (Eqs. 3-4) against independent references.

The reference for the exact methods is brute force in NumPy float64: the optimum of a
linear-fractional function over the weight box ``[w_lower, w_upper]`` sits at a vertex, so
``y_l`` / ``y_r`` are the min / max of ``sum(theta w) / sum(w)`` over all 2^M vertices (vertices
with ``sum(w) == 0`` excluded; none left means "does not fire": ``y_l = y_r = 0``).

Compile time dominates on CPU, so every method is evaluated by one jitted function on batches
of a fixed size, for a handful of rule counts (SHAPES); results are memoised per input.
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
#: rule counts that are compiled; other counts are padded up with rules that do not fire
SHAPES = (1, 3, 6, 8, 9, 12)
#: rows per jitted call (inputs are padded with rule bases that do not fire)
BATCH = 64
F32, F64 = jnp.float32, jnp.float64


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


def _rescale(wl, wu):
    """Scale each rule base by a power of two (exact) so its largest strength is in [0.5, 1):
    the ratios are scale invariant, and tiny strengths would lose digits in ``theta * w``."""
    _, e = np.frexp(np.maximum(wl.max(-1, keepdims=True), wu.max(-1, keepdims=True)))
    return np.ldexp(wl, -e), np.ldexp(wu, -e)


def brute_force(tl, tr, wl, wu):
    """Exact ``(y_l, y_r)`` by enumerating every vertex of the weight box; inputs (N, M)."""
    tl, tr, wl, wu = (np.asarray(a, np.float64) for a in (tl, tr, wl, wu))
    wl, wu = _rescale(wl, wu)
    V = _vertices(tl.shape[-1])
    W = np.where(V[None], wu[:, None, :], wl[:, None, :])  # (N, 2^M, M)
    den = W.sum(-1)
    ok = den > 0
    safe = np.where(ok, den, 1.0)
    yl = np.where(ok, np.einsum("nvm,nm->nv", W, tl) / safe, np.inf).min(-1)
    yr = np.where(ok, np.einsum("nvm,nm->nv", W, tr) / safe, -np.inf).max(-1)
    fires = ok.any(-1)
    return np.where(fires, yl, 0.0), np.where(fires, yr, 0.0)


def optimal_bases(theta, wl, wu, maximize, tol):
    """Normalised vertices ``W / sum(W)`` (K, M) whose ratio is within tol of the optimum."""
    wl, wu = _rescale(wl, wu)
    W = np.where(_vertices(theta.shape[-1]), wu, wl)
    den = W.sum(-1)
    W, den = W[den > 0], den[den > 0]
    if not len(W):
        return np.zeros((1, theta.shape[-1]))
    val = W @ theta / den
    near = np.abs(val - (val.max() if maximize else val.min())) <= tol
    return W[near] / den[near, None]


def assert_optimal_basis(xi, theta, wl, wu, maximize, tol=1e-9):
    """xi is the normalised weight vector of an optimal vertex of the box."""
    cands = optimal_bases(theta, wl, wu, maximize, tol * (1 + np.abs(theta).max()))
    assert np.abs(cands - xi).max(-1).min() <= 1e-9, (xi, cands)


def weighted_average(theta, w):
    w = np.asarray(w, np.float64)
    return (np.asarray(theta, np.float64) * w).sum(-1) / w.sum(-1)


def assert_basis_ok(xi, fires, atol):
    """xi >= 0 and sums to 1 where the rule base fires, all zero where it does not."""
    assert np.all(xi >= -atol)
    np.testing.assert_allclose(xi.sum(-1), np.where(fires, 1.0, 0.0), atol=atol)


# ------------------------------------------------------------------------------------------
# jitted evaluation of all methods at once, memoised


@functools.cache
def _all_methods():
    def f(tl, tr, wl, wu):
        out = {}
        for m in METHODS:
            yl, yr = type_reduce(tl, tr, wl, wu, m)
            xl, xr = type_reduce_basis(tl, tr, wl, wu, m)
            out[m] = (yl, yr, xl, xr)
        return out

    return jax.jit(f)


@functools.cache
def _all_grads():
    """Per method, reverse- and forward-mode Jacobians of (y_l, y_r) w.r.t. all four inputs,
    as arrays (2 modes, 2 outputs, 4 inputs, N, M)."""

    def f(tl, tr, wl, wu):
        out = {}
        for m in METHODS:
            g = functools.partial(type_reduce, method=m)
            rev = jax.vmap(jax.jacrev(g, argnums=(0, 1, 2, 3)))(tl, tr, wl, wu)
            fwd = jax.vmap(jax.jacfwd(g, argnums=(0, 1, 2, 3)))(tl, tr, wl, wu)
            out[m] = jnp.stack([jnp.stack([jnp.stack(d) for d in r]) for r in (rev, fwd)])
        return out

    return jax.jit(f)


_MEMO: dict = {}


def _batched(fn, args, dtype):
    """Apply fn to (N, M) inputs in chunks of BATCH rows; returns float64 NumPy pytrees."""
    args = [np.atleast_2d(np.asarray(a, np.float64)) for a in args]
    key = (fn, jnp.dtype(dtype).name, args[0].shape, *(a.tobytes() for a in args))
    if key in _MEMO:
        return _MEMO[key]
    n, m = args[0].shape
    assert m in SHAPES, m
    pad = -n % BATCH
    args = [np.concatenate([a, np.zeros((pad, m))]) for a in args]
    chunks = []
    for i in range(0, n + pad, BATCH):
        chunk = [jnp.asarray(a[i : i + BATCH], dtype) for a in args]
        chunks.append(jax.tree.map(lambda x: np.asarray(x, np.float64), fn()(*chunk)))
    out = jax.tree.map(lambda *xs: np.concatenate(xs, axis=-2 if xs[0].ndim > 1 else 0), *chunks)
    out = jax.tree.map(lambda x: x[..., :n, :] if x.ndim > 1 else x[:n], out)
    _MEMO[key] = out
    return out


def run(method, *args, dtype=F64):
    """(y_l, y_r, xi_l, xi_r) of one method for (N, M) inputs cast to dtype, as float64."""
    return _batched(_all_methods, args, dtype)[method]


def grads(method, *args):
    """float64 Jacobians (mode, output, input, N, M); mode 0 = reverse, 1 = forward."""
    return _batched(_all_grads, args, F64)[method]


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


def pad_rules(rng, cases, p):
    """Embed M-rule bases into p >= M rules at random positions; the extra rules never fire."""
    tl, tr, wl, wu = cases
    n, m = tl.shape
    out = [rng.normal(size=(n, p)) * 3, None, np.zeros((n, p)), np.zeros((n, p))]
    out[1] = out[0] + 1.0
    for i in range(n):
        pos = np.sort(rng.choice(p, m, replace=False))
        for k, a in enumerate((tl, tr, wl, wu)):
            out[k][i, pos] = a[i]
    return tuple(out)


@pytest.mark.parametrize("m", range(1, 13))
@pytest.mark.parametrize("method", EXACT)
def test_brute_force(method, m):
    rng = np.random.default_rng(1000 + m)
    n = 32 if m < 10 else 8
    p = min(s for s in SHAPES if s >= m)
    tl, tr, wl, wu = pad_rules(rng, random_cases(rng, n, m), p)
    yl, yr, xl, xr = run(method, tl, tr, wl, wu)
    rl, rr = brute_force(tl, tr, wl, wu)
    atol = 1e-12 * (1 + np.abs(np.concatenate([tl, tr], -1)).max())
    np.testing.assert_allclose(yl, rl, rtol=0, atol=atol)
    np.testing.assert_allclose(yr, rr, rtol=0, atol=atol)
    fires = wu.sum(-1) > 0
    assert_basis_ok(xl, fires, 1e-12)
    assert_basis_ok(xr, fires, 1e-12)
    assert np.all(xl[wu == 0] == 0) and np.all(xr[wu == 0] == 0)
    # Eq. 4, and the basis is an optimal vertex of the box, normalised
    np.testing.assert_allclose((tl * xl).sum(-1), yl, rtol=0, atol=atol)
    np.testing.assert_allclose((tr * xr).sum(-1), yr, rtol=0, atol=atol)
    for i in range(0, n, 2 if m >= 10 else 1):
        assert_optimal_basis(xl[i], tl[i], wl[i], wu[i], maximize=False)
        assert_optimal_basis(xr[i], tr[i], wl[i], wu[i], maximize=True)


# ------------------------------------------------------------------------------------------
# edge cases (all M = 6, exactly representable in float32 so both dtypes see the same data)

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
    "tie_at_optimum": (  # y_l = 0.5 = theta_l of rules 1 and 2 (any weight is optimal there)
        [0, 0.5, 0.5, 1, 1, 1],
        [0, 0.5, 0.5, 1, 1, 1],
        [0, 0.25, 0.5, 0.5, 0, 0],
        [0.5, 1, 0.75, 1, 0, 0],
    ),
    "all_consequents_equal": ([0.75] * 6, [1.25] * 6, [0.25, 0, 0.5, 0.25, 0, 1], [1] * 6),
    "point_consequents": (_T, _T, [0.25, 0.5, 0, 0.75, 0.25, 0.5], [1, 0.75, 0.5, 1, 0.5, 1]),
    "lower_equals_upper": (_T, _T + 0.5, [0.25, 0.5, 0, 0.75, 1, 0.5], None),
    "one_rule_fires": (_T, _T + 0.5, [0, 0, 0.25, 0, 0, 0], [0, 0, 0.5, 0, 0, 0]),
    "one_rule_fires_upper_only": (_T, _T + 0.5, [0] * 6, [0, 0, 0, 0.5, 0, 0]),
    "tiny_next_to_large": (  # y_r = 1: all weight may go to the rule with strength 2**-250
        [0, 0, 1, 0, 0, 0],
        [0, 0, 0, 1, 0, 0],
        [0] * 6,
        [0, 0, 1, 2.0**-250, 0, 0],
    ),
    "tiny_only_candidate": (  # y_r = 2**-10 is carried by a strength of 2**-1020 alone
        [2.0**-10, 2.0**-11, 0, 0, 0, 0],
        [2.0**-10, 2.0**-11, 0, 0, 0, 0],
        [2.0**-1020, 0, 0, 0, 0, 0],
        [2.0**-1020, 1, 0, 0, 0, 0],
    ),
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
F32_EDGE = [n for n in EDGE_NAMES if not n.startswith("tiny")]  # 0 in float32


@pytest.mark.parametrize("case", EDGE_NAMES)
@pytest.mark.parametrize("method", EXACT)
def test_edge_cases_vs_brute_force(method, case, dtype):
    if dtype == F32 and case not in F32_EDGE:
        pytest.skip("not representable in float32")
    i = EDGE_NAMES.index(case)
    tl, tr, wl, wu = (a[i : i + 1] for a in EDGE)
    yl, yr, xl, xr = (o[i : i + 1] for o in run(method, *EDGE, dtype=dtype))
    rl, rr = brute_force(tl, tr, wl, wu)
    tol = dict(rtol=TOL[dtype]["rtol"], atol=4 * TOL[dtype]["atol"])
    np.testing.assert_allclose(yl, rl, **tol)
    np.testing.assert_allclose(yr, rr, **tol)
    fires = wu.sum(-1) > 0
    assert_basis_ok(xl, fires, tol["atol"])
    assert_basis_ok(xr, fires, tol["atol"])
    if dtype == F64:
        assert_optimal_basis(xl[0], tl[0], wl[0], wu[0], maximize=False)
        assert_optimal_basis(xr[0], tr[0], wl[0], wu[0], maximize=True)


def test_edge_case_values_by_hand():
    """A few optima worked out by hand (independent of the brute-force code)."""
    names = EDGE_NAMES
    yl, yr, _, _ = run("exact", *EDGE)
    tl, tr, wl, wu = EDGE

    def at(name):
        i = names.index(name)
        return yl[i], yr[i]

    assert at("one_rule_fires") == pytest.approx((0.25, 0.75))
    assert at("one_rule_fires_upper_only") == pytest.approx((0.75, 1.25))
    assert at("all_consequents_equal") == pytest.approx((0.75, 1.25))
    assert at("tie_at_optimum") == pytest.approx((0.5, 11 / 14))
    assert at("tiny_next_to_large") == pytest.approx((0.0, 1.0))
    assert at("tiny_only_candidate") == pytest.approx((2.0**-11, 2.0**-10), rel=1e-12)
    i = names.index("lower_equals_upper")  # the type-1 weighted average
    assert at("lower_equals_upper") == pytest.approx(
        (weighted_average(tl[i], wl[i]), weighted_average(tr[i], wl[i]))
    )
    i = names.index("all_lower_zero")  # the extreme consequents among the firing rules
    assert at("all_lower_zero") == pytest.approx((tl[i][wu[i] > 0].min(), tr[i][wu[i] > 0].max()))


def _vertex_ratio(xi, theta, wl, wu, maximize):
    """float64 ratio of the vertex a basis selects (which rules take the upper strength is
    read off xi: those rules share the largest xi / w_upper, the others are below it by
    the factor w_lower / w_upper)."""
    q = xi / wu
    up = q >= q.max(-1, keepdims=True) * (1 - 1e-4)
    W = np.where(up, wu, wl)
    return (W * theta).sum(-1) / W.sum(-1)


@pytest.mark.parametrize("m", [3, 9])
@pytest.mark.parametrize("spread", [1e-6, 1e-7])
def test_exact_vertex_where_consequents_differ_below_ratio_rounding(m, spread):
    """float32 consequents 0.5 + O(spread) (a g1_hat rule base near its initial 1/m): every
    ratio rounds at ~3e-8, but the fixed-point test of "exact" forms differences of
    consequents and must still pick an optimal vertex of the (float32) data. Comparing the
    candidates' ratios, as "exact_onehot" does, picks a wrong one here."""
    rng = np.random.default_rng(7 + m)
    n = 256
    tl = (0.5 + spread * rng.standard_normal((n, m))).astype(np.float32).astype(np.float64)
    wl = rng.uniform(0, 0.5, (n, m)).astype(np.float32).astype(np.float64)
    wu = (wl + rng.uniform(0.05, 0.5, (n, m))).astype(np.float32).astype(np.float64)
    rl, rr = brute_force(tl, tl, wl, wu)

    def excess(method):  # how far the selected vertices fall short of the optimum, / spread
        _, _, xl, xr = run(method, tl, tl, wl, wu, dtype=F32)
        el = _vertex_ratio(xl, tl, wl, wu, False) - rl
        er = rr - _vertex_ratio(xr, tl, wl, wu, True)
        return max(el.max(), er.max()) / spread

    assert excess("exact") <= 1e-8  # float64 rounding of the check itself
    assert excess("exact_onehot") > 0.05  # what the test is for


def test_exact_ties_take_lower_for_y_l_and_upper_for_y_r(dtype):
    """A rule whose consequent equals a bound may take either strength (the bound does not
    change, the basis does): "exact" gives it the lower one at y_l and the upper one at
    y_r. So equal consequents (the adaptive systems' initial state) give xi_l and xi_r the
    normalised lower and upper strengths. Bases worked out by hand."""
    th = np.array(
        [
            [0.5347] * 6,  # all equal
            [0, 0.5, 0.5, 1, 1, 1],  # y_l = 0.5 = theta of rules 1, 2 ("tie_at_optimum")
            [0, 0.5, 1, 2, 3, 4],  # y_r = 0.5 = theta of rule 1 (rules 3-5 do not fire)
        ]
    )
    wl = np.array(
        [[0.25, 0, 0.5, 0.125, 0, 1], [0, 0.25, 0.5, 0.5, 0, 0], [0.5, 0.25, 0.25, 0, 0, 0]]
    )
    wu = np.array([[1, 0.5, 0.75, 1, 0.25, 1], [0.5, 1, 0.75, 1, 0, 0], [1, 1, 0.5, 0, 0, 0]])
    _, _, xl, xr = run("exact", th, th, wl, wu, dtype=dtype)
    tol = dict(rtol=TOL[dtype]["rtol"], atol=TOL[dtype]["atol"])
    np.testing.assert_allclose(xl[0], wl[0] / wl[0].sum(), **tol)
    np.testing.assert_allclose(xr[0], wu[0] / wu[0].sum(), **tol)
    # y_l = (0.5 * 0 + (0.25 + 0.5) * 0.5 + 0.5 * 1) / 1.75 = 0.5: rules 1, 2 take the lower
    np.testing.assert_allclose(xl[1], np.array([0.5, 0.25, 0.5, 0.5, 0, 0]) / 1.75, **tol)
    # y_r = (0.5 * 0 + 1 * 0.5 + 0.5 * 1) / 2 = 0.5: rule 1 takes the upper strength
    np.testing.assert_allclose(xr[2], np.array([0.5, 1, 0.5, 0, 0, 0]) / 2, **tol)


@pytest.mark.parametrize("method", METHODS)
def test_nothing_fires_convention(method, dtype):
    """All upper strengths zero: y_l = y_r = 0, xi = 0, finite gradients."""
    i = EDGE_NAMES.index("nothing_fires")
    yl, yr, xl, xr = (o[i] for o in run(method, *EDGE, dtype=dtype))
    assert yl == 0.0 and yr == 0.0
    assert np.all(xl == 0.0) and np.all(xr == 0.0)
    g = grads(method, *EDGE)[:, :, :, i]
    assert np.all(g == 0)  # finite, and zero: y = 0 is held, whatever the inputs


@pytest.mark.parametrize("method", METHODS)
def test_gradients_finite_at_edge_cases(method):
    g = grads(method, *EDGE)
    bad = [EDGE_NAMES[k] for k in np.nonzero(~np.isfinite(g).all(axis=(0, 1, 2, 4)))[0]]
    assert not bad
    # reverse mode == forward mode, relative to each case's gradient scale (with a strength of
    # 2**-250, terms of size 1 / w cancel, leaving rounding noise of order eps / w)
    scale = np.maximum(1.0, np.abs(g).max(axis=(0, 1, 2, 4), keepdims=True))
    np.testing.assert_allclose(g[0] / scale[0], g[1] / scale[0], rtol=0, atol=1e-12)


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
    n, m = 32, 6
    tl = rng.normal(size=(n, m)) * 0.01  # small consequents make theta * w underflow first
    tr = tl + rng.uniform(0, 0.01, (n, m))
    wl = rng.uniform(0.1, 1, (n, m)) * (rng.random((n, m)) > 0.3)
    wu = wl + rng.uniform(0.1, 1, (n, m))
    tl, tr, wl, wu = (a.astype(np.dtype(dtype)).astype(np.float64) for a in (tl, tr, wl, wu))
    rl, rr = brute_force(tl, tr, wl, wu)
    tiny = 1e-36 if dtype == F32 else 1e-306  # c * w stays a normal number
    rtol = 1e-5 if dtype == F32 else 1e-12
    for c in (1e6, 1.0, 1e-20, tiny):
        yl, yr, xl, xr = run(method, tl, tr, wl * c, wu * c, dtype=dtype)
        if method in EXACT:
            np.testing.assert_allclose(yl, rl, rtol=rtol, atol=rtol * 0.01, err_msg=str(c))
            np.testing.assert_allclose(yr, rr, rtol=rtol, atol=rtol * 0.01, err_msg=str(c))
        np.testing.assert_allclose(xl.sum(-1), 1.0, rtol=rtol)
        np.testing.assert_allclose(xr.sum(-1), 1.0, rtol=rtol)


# ------------------------------------------------------------------------------------------
# Nie-Tan and the type-1 basis


def test_nie_tan_closed_form(dtype):
    rng = np.random.default_rng(11)
    cases = random_cases(rng, 64, 9)
    tl, tr, wl, wu = (a.astype(np.dtype(dtype)).astype(np.float64) for a in cases)
    wl[0], wu[0] = 0.0, 0.0  # nothing fires
    yl, yr, xl, xr = run("nie_tan", tl, tr, wl, wu, dtype=dtype)
    s = (wl + wu).sum(-1, keepdims=True)
    ref = np.divide(wl + wu, s, out=np.zeros_like(wl), where=s > 0)
    np.testing.assert_allclose(xl, ref, **TOL[dtype])
    np.testing.assert_allclose(xr, ref, **TOL[dtype])
    scale = 1 + np.abs(np.concatenate([tl, tr], -1)).max()
    rtol = TOL[dtype]["rtol"]
    np.testing.assert_allclose(yl, (tl * ref).sum(-1), rtol=rtol, atol=rtol * scale)
    np.testing.assert_allclose(yr, (tr * ref).sum(-1), rtol=rtol, atol=rtol * scale)


def test_nie_tan_gradients_closed_form():
    """d y / d w_lower_i = d y / d w_upper_i = (theta_i - y) / sum(w_lower + w_upper), in both
    modes, at every edge case (incl. strengths of 2**-1020 next to 1).

    Regression: reverse mode formed theta / den**2 first, which underflowed for large
    normalised sums and dropped the ``-y / den`` term.
    """
    tl, tr, wl, wu = EDGE
    yl, yr, _, _ = run("nie_tan", *EDGE)
    g = grads("nie_tan", *EDGE)  # (mode, output, input, N, M)
    s = (wl + wu).sum(-1, keepdims=True)
    fires = s > 0
    dl = np.where(fires, (tl - yl[:, None]) / np.where(fires, s, 1), 0)
    dr = np.where(fires, (tr - yr[:, None]) / np.where(fires, s, 1), 0)
    for mode in (0, 1):
        for k in (2, 3):
            np.testing.assert_allclose(g[mode, 0, k], dl, rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(g[mode, 1, k], dr, rtol=1e-12, atol=1e-15)


def test_weighted_average_basis(dtype):
    """Each rule base (last axis) is normalised on its own.

    Regression: the sum ran over all axes, so a batch (N, M) was normalised as one block.
    """
    w = np.array([[0.5, 0.0, 1.5, 2.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.25, 0.0]])
    xi = np.asarray(weighted_average_basis(jnp.asarray(w, dtype)), np.float64)
    np.testing.assert_allclose(xi, [[0.125, 0, 0.375, 0.5], [0, 0, 0, 0], [0, 0, 1, 0]])
    g = jax.grad(lambda v: weighted_average_basis(v)[0])(jnp.zeros(4, dtype))
    assert np.all(np.isfinite(np.asarray(g)))


# ------------------------------------------------------------------------------------------
# float32 vs float64


@pytest.mark.parametrize("m", [6, 9])
@pytest.mark.parametrize("method", METHODS)
def test_float32_matches_float64(method, m):
    rng = np.random.default_rng(20 + m)
    tl, tr, wl, wu = (a.astype(np.float32).astype(np.float64) for a in random_cases(rng, 64, m))
    lo = run(method, tl, tr, wl, wu, dtype=F32)
    hi = run(method, tl, tr, wl, wu, dtype=F64)
    scale = 1 + np.abs(np.concatenate([tl, tr], -1)).max(-1)
    for k in (0, 1):  # y_l, y_r: 1e-5 relative to the consequent scale
        np.testing.assert_array_less(np.abs(lo[k] - hi[k]), 1e-5 * scale)


# ------------------------------------------------------------------------------------------
# gradients (float64) against central differences, away from ties


def smooth_cases(rng, n, m):
    """Distinct, well separated consequents and strictly positive strengths and FOUs."""
    tl = np.stack([rng.permutation(m) + rng.uniform(-0.2, 0.2, m) for _ in range(n)])
    tr = tl + rng.uniform(0.3, 1.0, (n, m))
    wl = rng.uniform(0.2, 1.0, (n, m))
    wu = wl + rng.uniform(0.2, 1.0, (n, m))
    return tl, tr, wl, wu


def central_differences(method, args, h=1e-6):
    """d(y_l, y_r)/d(inputs) as (2 outputs, 4 inputs, N, M) by central differences."""
    args = [np.asarray(a, np.float64) for a in args]
    n, m = args[0].shape
    rows = [[], [], [], []]
    for k in range(4):
        for j in range(m):
            for s in (h, -h):
                for a in range(4):
                    x = args[a].copy()
                    if a == k:
                        x[:, j] += s
                    rows[a].append(x)
    yl, yr, _, _ = run(method, *(np.concatenate(r) for r in rows))
    y = np.stack([yl, yr]).reshape(2, 4, m, 2, n)
    d = (y[:, :, :, 0] - y[:, :, :, 1]) / (2 * h)  # (2, 4, M, N)
    return d.transpose(0, 1, 3, 2)


@pytest.mark.parametrize("method", METHODS)
def test_gradients_vs_central_differences(method):
    rng = np.random.default_rng(100)
    args = smooth_cases(rng, 6, 9)
    rl, rr = brute_force(*args)  # stay away from switches: no consequent near the optimum
    assert np.abs(args[0] - rl[:, None]).min() > 0.01 and np.abs(args[1] - rr[:, None]).min() > 0.01
    g = grads(method, *args)
    fd = central_differences(method, args)
    np.testing.assert_allclose(g[0], fd, atol=1e-7)
    np.testing.assert_allclose(g[1], fd, atol=1e-7)


def test_check_grads_exact():
    """jax.test_util.check_grads (order 1, fwd and rev) on the default method."""
    f = jax.jit(type_reduce)
    rng = np.random.default_rng(101)
    args = tuple(jnp.asarray(a[0]) for a in smooth_cases(rng, 1, 9))
    check_grads(f, args, order=1, modes=("rev", "fwd"))


@pytest.mark.parametrize("method", EXACT)
def test_gradient_values(method):
    """Closed-form derivatives at the optimum (envelope theorem, W the optimal vertex):
    d y_l / d theta_l = xi_l and d y_l / d w_i = (theta_l_i - y_l) / sum(W) for the bound in use.
    """
    rng = np.random.default_rng(5)
    tl, tr, wl, wu = smooth_cases(rng, 8, 9)
    yl, yr, xl, xr = run(method, tl, tr, wl, wu)
    g = grads(method, tl, tr, wl, wu)[0]  # reverse mode: (output, input, N, M)
    np.testing.assert_allclose(g[0, 0], xl, atol=1e-12)
    np.testing.assert_allclose(g[1, 1], xr, atol=1e-12)
    assert np.all(g[0, 1] == 0) and np.all(g[1, 0] == 0)
    # y_l: upper strength where theta_l < y_l, lower elsewhere (no ties in these cases)
    up = tl < yl[:, None]
    d = (tl - yl[:, None]) / np.where(up, wu, wl).sum(-1, keepdims=True)
    np.testing.assert_allclose(g[0, 3], np.where(up, d, 0), atol=1e-12)
    np.testing.assert_allclose(g[0, 2], np.where(up, 0, d), atol=1e-12)
    # y_r: upper strength where theta_r > y_r
    up = tr > yr[:, None]
    d = (tr - yr[:, None]) / np.where(up, wu, wl).sum(-1, keepdims=True)
    np.testing.assert_allclose(g[1, 3], np.where(up, d, 0), atol=1e-12)
    np.testing.assert_allclose(g[1, 2], np.where(up, 0, d), atol=1e-12)


# ------------------------------------------------------------------------------------------
# properties (hypothesis). Rule bases of 1..8 rules are padded to 8 with rules that do not
# fire, so nothing recompiles; the padding must get zero basis weight.

M_PAD = 8
HYP = settings(max_examples=60, deadline=None)

_val = st.floats(-10, 10, allow_nan=False, allow_infinity=False)
_unit = st.floats(0, 1, allow_nan=False, allow_infinity=False)


def _vec(elements):
    return st.lists(elements, min_size=M_PAD, max_size=M_PAD).map(np.array)


@st.composite
def rule_bases(draw, fou=True):
    m = draw(st.integers(1, M_PAD))
    tl = draw(_vec(_val))
    tr = tl + draw(_vec(st.floats(0, 5)))
    wl = draw(_vec(_unit))
    wu = wl + draw(_vec(_unit)) if fou else wl.copy()
    active = np.arange(M_PAD) < m
    wl, wu = np.where(active, wl, 0.0), np.where(active, wu, 0.0)
    # XLA:CPU flushes subnormals to zero: treat them as zero in the reference too
    tiny = np.finfo(np.float64).tiny
    return tl, tr, np.where(wl < tiny, 0.0, wl), np.where(wu < tiny, 0.0, wu)


def _scale(tl, tr):
    return 1.0 + np.abs(np.concatenate([tl, tr])).max()


@HYP
@given(case=rule_bases())
def test_prop_interval_bounds_optimal(case):
    tl, tr, wl, wu = case
    rl, rr = brute_force(tl[None], tr[None], wl[None], wu[None])
    eps = 1e-12 * _scale(tl, tr)
    fires = wu > 0
    for method in METHODS:
        yl, yr, xl, xr = (o[0] for o in run(method, tl, tr, wl, wu))
        assert yl <= yr + eps, method
        if fires.any():  # bounds over the rules that fire (hence also over all rules)
            assert tl[fires].min() - eps <= yl and yr <= tr[fires].max() + eps, method
            np.testing.assert_allclose([xl.sum(), xr.sum()], 1.0, atol=1e-12, err_msg=method)
        else:
            assert yl == 0 and yr == 0, method
        assert np.all(xl[~fires] == 0) and np.all(xr[~fires] == 0), method
        assert np.all(xl >= 0) and np.all(xr >= 0), method
        assert abs(yl - tl @ xl) <= eps and abs(yr - tr @ xr) <= eps, method  # Eq. 4
        if method in EXACT:
            assert abs(yl - rl[0]) <= eps and abs(yr - rr[0]) <= eps, method
        else:  # Nie-Tan lies inside the exact interval
            assert rl[0] - eps <= yl and yr <= rr[0] + eps, method


@HYP
@given(case=rule_bases(fou=False))
def test_prop_zero_fou_is_type1(case):
    tl, tr, w, _ = case
    assume(w.sum() > 0)
    eps = 1e-12 * _scale(tl, tr)
    xi = w / w.sum()
    for method in METHODS:
        yl, yr, xl, xr = (o[0] for o in run(method, tl, tr, w, w))
        np.testing.assert_allclose(xl, xi, atol=1e-12, err_msg=method)
        np.testing.assert_allclose(xr, xi, atol=1e-12, err_msg=method)
        assert abs(yl - weighted_average(tl, w)) <= eps, method
        assert abs(yr - weighted_average(tr, w)) <= eps, method


@HYP
@given(case=rule_bases(), perm=st.permutations(range(M_PAD)))
def test_prop_permutation(case, perm):
    tl, tr, wl, wu = case
    perm = np.asarray(perm)
    inv = np.argsort(perm)
    eps = 1e-12 * _scale(tl, tr)
    for method in METHODS:
        yl, yr, xl, xr = (o[0] for o in run(method, tl, tr, wl, wu))
        pl, pr, pxl, pxr = (o[0] for o in run(method, tl[perm], tr[perm], wl[perm], wu[perm]))
        assert abs(pl - yl) <= eps and abs(pr - yr) <= eps, method
        if method == "nie_tan":
            np.testing.assert_allclose(pxl[inv], xl, atol=1e-12)
            np.testing.assert_allclose(pxr[inv], xr, atol=1e-12)
            continue
        # equivariant wherever the optimal vertex is unique; with a tie at the optimum (a
        # consequent equal to y) any optimal vertex will do
        for xi, p_xi, th, mx in ((xl, pxl, tl, False), (xr, pxr, tr, True)):
            cands = optimal_bases(th, wl, wu, mx, 1e-9 * _scale(tl, tr))
            assert np.abs(cands - p_xi[inv]).max(-1).min() <= 1e-9, method
            if np.ptp(cands, axis=0).max() <= 1e-12:
                np.testing.assert_allclose(p_xi[inv], xi, atol=1e-9, err_msg=method)


def test_bench_fuzzy_smoke():
    """The dev microbenchmark (``benchmarks/bench_fuzzy.py``, outside the package) still runs."""
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).parents[1] / "benchmarks" / "bench_fuzzy.py"
    spec = importlib.util.spec_from_file_location("bench_fuzzy", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    format_table, type_reduction_throughput = mod.format_table, mod.type_reduction_throughput

    rows = type_reduction_throughput(M=3, batch=8, methods=("exact", "nie_tan"), repeats=2)
    assert [r["method"] for r in rows] == ["exact", "nie_tan"]
    assert all(r["calls_per_s"] > 0 and r["compile_s"] > 0 for r in rows)
    assert rows[0]["max_dev"] == 0.0
    assert "calls/s" in format_table(rows)


@pytest.mark.parametrize("method", METHODS)
def test_rule_axis_anywhere(method):
    """``axis`` picks the rule axis: rules first with a batch of 2 x 3 bases, against the
    default last-axis call on the same bases."""
    rng = np.random.default_rng(7)
    tl, tr, wl, wu = random_cases(rng, 6, 5)
    lead = [jnp.asarray(a.reshape(2, 3, 5)) for a in (tl, tr, wl, wu)]
    first = [jnp.moveaxis(a, -1, 0) for a in lead]  # (5, 2, 3)
    xl, xr = type_reduce_basis(*lead, method=method)
    fl, fr = type_reduce_basis(*first, method=method, axis=0)
    np.testing.assert_allclose(jnp.moveaxis(fl, 0, -1), xl, rtol=0, atol=1e-12)
    np.testing.assert_allclose(jnp.moveaxis(fr, 0, -1), xr, rtol=0, atol=1e-12)
    yl, yr = type_reduce(*first, method=method, axis=0)
    np.testing.assert_allclose(yl, jnp.sum(lead[0] * xl, -1), rtol=0, atol=1e-12)
    np.testing.assert_allclose(yr, jnp.sum(lead[1] * xr, -1), rtol=0, atol=1e-12)
