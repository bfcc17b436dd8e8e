"""Issue 29's reference library: every kind's analytic X_d', X_d'' against ``jax.jacfwd``, its
float32 increment against a float64 difference, the fits against independent references
(the closed-form rest-to-rest polynomials, optimality, SciPy's natural spline), the sample
files, mixed-kind batches in the lanes layout, the closed loop (PTCM, Table 2, the default
family) on every kind in float64 and float32, and the ``[reference]`` table of the simulate
configuration (defaults bit-identical to the paper's helix; bad input exits 2 naming the
field).

The closed loops of all the general kinds run as one batch (one compiled program per
dtype): the references are padded to common shapes and stacked, one gain set per kind.
"""

import functools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import f64
from scipy.interpolate import CubicSpline

import jaxquad as jq
from jaxquad.cli import main
from jaxquad.config import ConfigError, load_config, parse_config
from jaxquad.plant import references as R
from jaxquad.plant.references import poly
from jaxquad.sim.lanes import to_lanes

F32, F64 = jnp.float32, jnp.float64
EPS32 = float(np.finfo(np.float32).eps)
DT = 1e-3
PATH = [[0, 0, 1, 0], [1, 0, 1.5, 0.2], [1, 1, 2, 0.4], [0, 1, 1, 0]]  # [x, y, z, psi]
SAMPLE_T = np.linspace(0.0, 6.0, 31)


def sample_points(t):
    """A smooth path sampled for the ``sampled`` kind (N, 4)."""
    return np.stack([1.5 * np.cos(0.8 * t), 1.5 * np.sin(0.8 * t), 1 + 0.1 * t, 0.1 * t], 1)


def build(kind, dtype):
    """One reference of each kind, moving at 1-1.3 m/s within 5 s (faster than the helix)."""
    if kind == "helix":
        return R.default_reference(dtype)
    if kind == "hover":
        return R.hover(0.5, -0.5, 1.5, 0.3, dtype=dtype)
    if kind == "steps":
        return R.steps(PATH[:3], [0.0, 1.0, 3.0], blend=1.5, dtype=dtype)
    if kind == "circle":  # a helix with yaw rate, clockwise, phase-shifted
        # not phase = psi(0) = 0.3: then Eq. 10's roll argument is exactly 0 at step 0, where
        # u1 = 0 scales it by 1/tiny, and its sign (the saturated first command) is rounding
        return R.circle((0.2, -0.1), 1.5, 8.0, 1.0, 0.1, 0.1, 0.2, 0.7, True, dtype=dtype)
    if kind == "lemniscate":
        return R.lemniscate((0.0, 0.0), 2.0, 2.0, 10.0, 1.0, 0.05, 0.0, 0.1, dtype=dtype)
    if kind == "waypoints":
        return R.waypoints(PATH, speed=1.0, dtype=dtype)
    if kind == "waypoints_snap":
        return R.waypoints(PATH, times=[0.0, 1.5, 3.0, 4.5], order="snap", dtype=dtype)
    if kind == "sampled":
        return R.sampled(SAMPLE_T, sample_points(SAMPLE_T), dtype=dtype)
    raise ValueError(kind)


KINDS = ["helix", "hover", "steps", "circle", "lemniscate", "waypoints", "waypoints_snap",
         "sampled"]  # fmt: skip
GENERAL = KINDS[1:]


def knots(ref):
    return [] if isinstance(ref, R.HelixReference) else [float(k) for k in f64(ref.knots)]


def times(ref, lo=-1.0, hi=10.0):
    """A grid, every knot and both sides of it (a step that crosses it)."""
    ks = [k for k in knots(ref) if np.isfinite(k)]
    near = [k + d for k in ks for d in (-0.6 * DT, -1e-7, 0.0, 1e-7, 0.4 * DT)]
    return np.unique(np.concatenate([np.linspace(lo, hi, 111), near]))


# --------------------------------------------------------------------------------------------
# analytic derivatives, float64
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_derivatives_match_jacfwd_of_the_position(kind):
    ref = build(kind, F64)
    ts = jnp.asarray(times(ref, hi=12.0), F64)
    pos = lambda t: R.reference(ref, t)[0]  # noqa: E731
    vel = lambda t: R.reference(ref, t)[1]  # noqa: E731
    d1 = jax.jit(jax.vmap(jax.jacfwd(pos)))(ts)
    d2 = jax.jit(jax.vmap(jax.jacfwd(vel)))(ts)
    _, v, a = jax.jit(jax.vmap(lambda t: R.reference(ref, t)))(ts)
    for name, got, want in (("X_d'", v, d1), ("X_d''", a, d2)):
        scale = max(1.0, float(jnp.abs(want).max()))
        np.testing.assert_allclose(f64(got), f64(want), rtol=0, atol=1e-10 * scale, err_msg=name)
    assert np.all(f64(v)[:, 1:3] == 0) and np.all(f64(a)[:, 1:3] == 0)  # phi, theta: Eq. 10


# --------------------------------------------------------------------------------------------
# the float32 increment of the shifted frame
# --------------------------------------------------------------------------------------------
_increment = jax.jit(jax.vmap(R.reference_increment, in_axes=(None, 0, None)))
_state = jax.jit(jax.vmap(R.reference_state, in_axes=(None, 0)))
_reference = jax.jit(jax.vmap(R.reference, in_axes=(None, 0)))


def cast64(ref):
    return jax.tree.map(lambda a: jnp.asarray(a, F64), ref)


@pytest.mark.parametrize("kind", KINDS)
def test_float32_increment_is_accurate_to_ulps_of_the_increment(kind):
    """float32 ``X_ref(t + dt) - X_ref(t)`` at float32 times on [-1, 10] s and across every
    knot, against the float64 difference of the same reference (its float32 leaves in
    float64): within 8 ulps of the block's largest increment (positions: max |X_d'| dt;
    rates: max |X_d''| dt). For a step across a knot, where those leaves are discontinuous
    by ulps of the *position* (which the increment rightly ignores), against the float64
    increment instead, which is checked first against the float64 difference of the float64
    reference. The naive float32 difference is off by hundreds to thousands of those ulps."""
    r32, r64 = build(kind, F32), build(kind, F64)
    t32 = jnp.asarray(times(r32), F32)
    dt32 = jnp.asarray(DT, F32)
    t, dt = f64(t32), float(dt32)
    t64, tdt64, dt64 = jnp.asarray(t), jnp.asarray(t + dt), jnp.asarray(dt)
    # float64: the increment is the difference, to the rounding of values ~1
    inc64 = f64(_increment(r64, t64, dt64))
    np.testing.assert_allclose(inc64, f64(_state(r64, tdt64) - _state(r64, t64)), atol=1e-13)
    rc = cast64(r32)
    want = f64(_state(rc, tdt64) - _state(rc, t64))
    if knots(rc):
        seg = jax.vmap(poly.segment, in_axes=(None, 0))
        crossing = f64(seg(rc.knots, t64)) != f64(seg(rc.knots, tdt64))
        want = np.where(crossing[:, None], f64(_increment(rc, t64, dt64)), want)
    got = f64(_increment(r32, t32, dt32))
    naive = f64(_state(r32, jnp.asarray(t + dt, F32)) - _state(r32, t32))
    _, v, a = (f64(x) for x in _reference(rc, t64))
    for block, scale in ((slice(0, 6), np.abs(v).max() * dt), (slice(6, 12), np.abs(a).max() * dt)):
        err = np.abs(got[:, block] - want[:, block]).max()
        if scale == 0:  # hover: every increment exactly zero
            assert err == 0 and np.all(got[:, block] == 0)
            continue
        assert err <= 8 * EPS32 * scale, (kind, block, err / (EPS32 * scale))
        if block.start == 0:
            assert np.abs(naive[:, block] - want[:, block]).max() > 100 * EPS32 * scale


@pytest.mark.parametrize("kind", GENERAL)
def test_shared_reference_table_rows_are_the_reference_at_the_step_times(kind):
    """A general reference shared by every lane is tabulated before the rollout
    (:mod:`jaxquad.plant.references.table`): its float32 rows at 6 s of step times k dt
    (every knot of the 5-s missions crossed) are as close as the direct float32 evaluation
    at those times to the float64 values and increments of the same float32 leaves, within
    4 ulps of each block's largest value (measured: the direct evaluation 0-15 ulps from
    float64, degree 7 the worst, the table at most 3 ulps further; a row one step off would
    be thousands of ulps away). The rollout takes the table for a shared general reference
    only; a per-lane one and the helix keep their own forms."""
    from jaxquad.plant.references import table
    from jaxquad.sim import closed_loop as cl

    r32, n = build(kind, F32), 6000
    dt32 = jnp.asarray(DT, F32)
    tab = jax.jit(table.tabulate, static_argnums=1)(r32, n, dt32)
    t32 = jnp.arange(n).astype(F32) * dt32
    t64, rc, dt64 = jnp.asarray(f64(t32)), cast64(r32), jnp.asarray(float(dt32))
    want = [f64(x) for x in _reference(rc, t64)] + [f64(_increment(rc, t64, dt64))]
    direct = [f64(x) for x in _reference(r32, t32)] + [f64(_increment(r32, t32, dt32))]
    for name, got, w, d in zip(("pos", "vel", "acc", "inc"), tab, want, direct, strict=True):
        for block in (slice(0, 6), slice(6, 12)) if name == "inc" else (slice(0, 6),):
            ulp = EPS32 * np.abs(w[:, block]).max()
            g, w_, d_ = f64(got)[:, block], w[:, block], d[:, block]
            assert np.abs(g - w_).max() <= np.abs(d_ - w_).max() + 4 * ulp, (kind, name, block)
    cfg = jq.SimConfig(duration=1.0)
    lanes = jax.tree.map(lambda a: a[..., None], r32)
    assert cl._use_table(r32, (), cfg) and cl._use_table(lanes, (4,), cfg)
    per_lane = jax.tree.map(lambda a: jnp.broadcast_to(a[..., None], (*a.shape, 4)), r32)
    assert not cl._use_table(per_lane, (4,), cfg)
    assert not cl._use_table(R.default_reference(F32), (), cfg)


def test_increment_of_a_step_across_several_knots():
    """Samples 0.4 ms apart (API use; the configuration keeps segments >= dt): a 1-ms step
    crosses two or three knots, and the increment is off by ~the jerk's jumps x dt^3 only."""
    ts = np.arange(0.0, 0.05, 4e-4)
    ref = R.sampled(ts, sample_points(ts), dtype=F64)
    t = np.arange(0.015, 0.035, 3.7e-4)  # away from the natural ends (large jerk there)
    got = f64(_increment(ref, jnp.asarray(t), jnp.asarray(DT)))
    want = f64(_state(ref, jnp.asarray(t + DT)) - _state(ref, jnp.asarray(t)))
    # the spline's jerk jumps by ~h x^(4) ~ 2.4e-4 m/s^3 at each knot: ~jump dt^3 / 6 in the
    # positions, ~jump dt^2 / 2 in the rates
    np.testing.assert_allclose(got[:, :6], want[:, :6], rtol=0, atol=1e-13)
    np.testing.assert_allclose(got[:, 6:], want[:, 6:], rtol=0, atol=5e-10)


# --------------------------------------------------------------------------------------------
# fits: waypoints, steps, sampled
# --------------------------------------------------------------------------------------------
def _left_right(ref, k):
    """Derivatives (D + 1, 4) of segment k - 1 at its end and of segment k at its start."""
    c = f64(ref.coef)
    h = float(ref.knots[k] - ref.knots[k - 1])
    left = np.stack(poly.derivatives(list(np.moveaxis(c[:, k - 1], -1, 0)), h))
    return left, np.moveaxis(c[:, k], -1, 0)


@pytest.mark.parametrize("order, r", [("jerk", 3), ("snap", 4)])
def test_waypoints_pass_through_and_are_smooth(order, r):
    """Minimum-r-th-derivative path: through every waypoint at its time, derivatives 1..2r-2
    continuous at the inner waypoints, at rest (1..r-1 zero) at both ends, C(r-1) into the
    holds; the first variation of the cost vanishes (optimality)."""
    tw = np.array([0.0, 1.5, 3.2, 4.5])
    ref = R.waypoints(PATH, times=tw, order=order, dtype=F64)
    pos, vel, acc = (f64(x) for x in _reference(ref, jnp.asarray(tw)))
    want = np.asarray(PATH, np.float64)[:, [2, 3, 0, 1]]  # z, psi, x, y
    np.testing.assert_allclose(pos[:, [0, 3, 4, 5]], want, atol=1e-12)
    for k in range(2, len(tw)):  # inner waypoints: segments k - 1 | k (segment 0 is the hold)
        left, right = _left_right(ref, k)
        scale = np.abs(right).max(axis=1, keepdims=True) + 1.0
        np.testing.assert_allclose(left[: 2 * r - 1], right[: 2 * r - 1], atol=1e-9 * scale.max())
    np.testing.assert_allclose(vel[[0, -1]], 0, atol=1e-12)
    np.testing.assert_allclose(acc[[0, -1]], 0, atol=1e-12)
    left, right = _left_right(ref, len(tw))  # into the last hold: C(r-1)
    np.testing.assert_allclose(left[:r], right[:r], atol=1e-9)
    # optimality: int p^(r) phi^(r) dt = 0 for any admissible phi (zero with r - 1
    # derivatives at every waypoint): phi = sin^2r(pi (t - t_k) / T_k) on each leg
    tt = np.linspace(tw[0], tw[-1], 10001)
    leg = np.clip(np.searchsorted(tw, tt, side="right") - 1, 0, len(tw) - 2)
    u = (tt - tw[leg]) / np.diff(tw)[leg]

    def nth(f, n):
        for _ in range(n):
            f = jax.jacfwd(f)
        return f

    p_r = f64(jax.vmap(nth(lambda t: R.reference(ref, t)[0], r))(jnp.asarray(tt)))
    phi = lambda uu: jnp.sin(jnp.pi * uu) ** (2 * r)  # noqa: E731
    phi_r = f64(jax.vmap(nth(phi, r))(jnp.asarray(u))) / np.diff(tw)[leg] ** r
    integral = lambda f: np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(tt))  # noqa: E731 trapezoid
    for axis in (0, 3, 4, 5):  # z, psi, x, y
        inner = integral(p_r[:, axis] * phi_r)
        norm = np.sqrt(integral(p_r[:, axis] ** 2) * integral(phi_r**2))
        assert abs(inner) < 1e-6 * norm, (axis, inner / norm)


@pytest.mark.parametrize(
    "order, s", [("jerk", lambda u: 10 * u**3 - 15 * u**4 + 6 * u**5),
                 ("snap", lambda u: 35 * u**4 - 84 * u**5 + 70 * u**6 - 20 * u**7)],
)  # fmt: skip
def test_two_waypoints_are_the_closed_form_rest_to_rest_polynomial(order, s):
    a, b, T = np.array([0.3, -1.0, 1.0, 0.1]), np.array([1.3, 0.5, 2.0, -0.4]), 2.5
    ref = R.waypoints([a, b], times=[1.0, 1.0 + T], order=order, dtype=F64)
    tt = np.linspace(0.0, 5.0, 101)
    got = f64(_reference(ref, jnp.asarray(tt))[0])[:, [4, 5, 0, 3]]  # x, y, z, psi
    want = a + (b - a) * s(np.clip((tt - 1.0) / T, 0, 1))[:, None]
    np.testing.assert_allclose(got, want, atol=1e-12)


def test_steps_blend_is_minimum_jerk_and_c2():
    ref = R.steps(PATH[:3], [0.0, 1.0, 3.0], blend=1.5, dtype=F64)
    tt = np.linspace(-1.0, 6.0, 701)
    pos, vel, acc = (f64(x) for x in _reference(ref, jnp.asarray(tt)))
    p = np.asarray(PATH[:3], np.float64)
    s = lambda u: 10 * u**3 - 15 * u**4 + 6 * u**5  # noqa: E731
    want = p[0] + (p[1] - p[0]) * s(np.clip((tt - 1.0) / 1.5, 0, 1))[:, None]
    want += (p[2] - p[1]) * s(np.clip((tt - 3.0) / 1.5, 0, 1))[:, None]
    np.testing.assert_allclose(pos[:, [4, 5, 0, 3]], want, atol=1e-12)
    for k in range(1, ref.knots.shape[0]):
        left, right = _left_right(ref, k)
        np.testing.assert_allclose(left[:3], right[:3], atol=1e-12)  # X_d, X_d', X_d''


def test_sampled_reproduces_samples_and_is_scipys_natural_spline():
    p = sample_points(SAMPLE_T)
    ref = R.sampled(SAMPLE_T, p, dtype=F64)
    pos = f64(_reference(ref, jnp.asarray(SAMPLE_T))[0])[:, [4, 5, 0, 3]]
    np.testing.assert_allclose(pos, p, atol=1e-12)
    tt = np.linspace(0.0, 6.0, 601)
    spline = CubicSpline(SAMPLE_T, p, bc_type="natural")
    got = [f64(x)[:, [4, 5, 0, 3]] for x in _reference(ref, jnp.asarray(tt))]
    for m in range(3):
        np.testing.assert_allclose(got[m], spline(tt, m), atol=1e-10, err_msg=f"derivative {m}")
    for k in range(1, ref.knots.shape[0]):  # C2 at every knot
        left, right = _left_right(ref, k)
        np.testing.assert_allclose(left[:3], right[:3], atol=1e-10)
    # outside the samples: constant velocity
    _, v, a = (f64(x) for x in _reference(ref, jnp.asarray([-2.0, 8.0])))
    np.testing.assert_allclose(a, 0, atol=1e-12)
    np.testing.assert_allclose(v[:, [4, 5, 0, 3]], spline([0.0, 6.0], 1), atol=1e-10)


# --------------------------------------------------------------------------------------------
# sample files
# --------------------------------------------------------------------------------------------
def write_csv(path, t, p, header="t,x,y,z,psi"):
    rows = [header] + [
        ",".join(repr(float(v)) for v in (ti, *pi)) for ti, pi in zip(t, p, strict=True)
    ]
    path.write_text("\n".join(rows) + "\n")
    return path


def test_read_samples_csv_and_npz(tmp_path):
    p = sample_points(SAMPLE_T)
    t, q = R.read_samples(write_csv(tmp_path / "a.csv", SAMPLE_T, p))
    np.testing.assert_array_equal(t, SAMPLE_T)
    np.testing.assert_array_equal(q, p)
    # columns in any order, extra columns ignored, comments skipped
    text = "# a comment\npsi,z,extra,y,x,t\n" + "\n".join(
        ",".join(repr(float(v)) for v in (r[3], r[2], 7, r[1], r[0], ti))
        for ti, r in zip(SAMPLE_T, p, strict=True)
    )
    (tmp_path / "b.csv").write_text(text + "\n")
    t, q = R.read_samples(tmp_path / "b.csv")
    np.testing.assert_array_equal(q, p)
    np.savez(tmp_path / "c.npz", t=SAMPLE_T, x=p[:, 0], y=p[:, 1], z=p[:, 2], psi=p[:, 3])
    t, q = R.read_samples(tmp_path / "c.npz")
    np.testing.assert_array_equal(t, SAMPLE_T)
    np.testing.assert_array_equal(q, p)


@pytest.mark.parametrize(
    "case, match",
    [
        ("non_monotone", r"time column 't' must be strictly increasing \(rows 2 and 3"),
        ("repeated_time", r"time column 't' must be strictly increasing \(rows 1 and 2"),
        ("nan", r"column 'z' is not finite at row 3"),
        ("inf_time", r"column 't' is not finite at row 4"),
        ("missing_column", r"missing columns \['psi'\]"),
        ("one_row", r"need N >= 2"),
        ("not_a_number", r"not a number"),
    ],
)
def test_read_samples_rejects_bad_files(case, match, tmp_path):
    t, p = np.arange(6.0), np.zeros((6, 4))
    header = "t,x,y,z,psi"
    if case == "non_monotone":
        t[3] = 1.5
    elif case == "repeated_time":
        t[2] = t[1]
    elif case == "nan":
        p[3, 2] = np.nan
    elif case == "inf_time":
        t[4] = np.inf
    elif case == "missing_column":
        header = "t,x,y,z,yaw"
    elif case == "one_row":
        t, p = t[:1], p[:1]
    path = write_csv(tmp_path / "s.csv", t, p, header)
    if case == "not_a_number":
        path.write_text(header + "\n0,1,2,3,four\n")
    with pytest.raises(ValueError, match=match) as err:
        R.read_samples(path)
    assert str(path) in str(err.value)
    if case in ("non_monotone", "nan"):  # the NPZ path checks the same
        np.savez(tmp_path / "s.npz", t=t, x=p[:, 0], y=p[:, 1], z=p[:, 2], psi=p[:, 3])
        with pytest.raises(ValueError, match=match):
            R.read_samples(tmp_path / "s.npz")


# --------------------------------------------------------------------------------------------
# batches of mixed kinds (lanes layout), many segments
# --------------------------------------------------------------------------------------------
@pytest.mark.optimized
def test_mixed_kinds_in_lanes_match_each_reference():
    """Stacked into lanes, every kind evaluates bit for bit as its padded unbatched self
    (the lanes contract), and padded (more segments, degree, harmonics: zero terms) to
    within ulps of itself unpadded (XLA may contract a different multiply-add)."""
    refs = [build(k, F32) for k in GENERAL]
    stacked = R.stack(refs)
    lanes = to_lanes(stacked)
    state, increment = jax.jit(R.reference_state), jax.jit(R.reference_increment)
    dt = jnp.asarray(DT, F32)
    for t in (0.0, 0.9996, 2.37, 4.5):
        t = jnp.asarray(t, F32)
        got = state(lanes, t), increment(lanes, t, dt)
        for i, ref in enumerate(refs):
            padded = jax.tree.map(lambda a, i=i: a[i], stacked)
            for g, w, u in zip(
                got, (state(padded, t), increment(padded, t, dt)),
                (state(ref, t), increment(ref, t, dt)), strict=True,
            ):  # fmt: skip
                np.testing.assert_array_equal(np.asarray(g)[:, i], np.asarray(w), GENERAL[i])
                scale = np.abs(f64(u)).max()
                np.testing.assert_allclose(f64(w), f64(u), atol=4 * EPS32 * scale)


def test_many_segments_bisection_lookup():
    """Above :data:`~poly.LINEAR_SEARCH_MAX` segments the lookup bisects: same segments as
    NumPy's ``searchsorted``, the spline still through its samples."""
    ts = np.sort(np.random.default_rng(0).uniform(0, 30, 70))
    p = sample_points(ts)
    ref = R.sampled(ts, p, dtype=F64)
    assert ref.knots.shape[0] > poly.LINEAR_SEARCH_MAX
    tt = np.concatenate([ts, np.linspace(-1, 31, 301)])
    seg = f64(jax.vmap(lambda t: poly.segment(ref.knots, t))(jnp.asarray(tt)))
    want = np.maximum(np.searchsorted(f64(ref.knots)[1:], tt, side="right"), 0)
    np.testing.assert_array_equal(seg, want)
    pos = f64(_reference(ref, jnp.asarray(ts))[0])[:, [4, 5, 0, 3]]
    np.testing.assert_allclose(pos, p, atol=1e-11)


def test_reference_parameters_are_differentiable():
    def f(period, radius):
        ref = R.lemniscate(a=radius, b=radius, period=period, dtype=F64)
        return R.reference(ref, jnp.asarray(3.0, F64))[2][4]  # x_d'' = -a w^2 sin(w t)

    g = jax.grad(f, argnums=(0, 1))(jnp.asarray(10.0, F64), jnp.asarray(2.0, F64))
    w = 2 * np.pi / 10.0
    np.testing.assert_allclose(float(g[1]), -(w**2) * np.sin(3 * w), rtol=1e-12)
    assert np.isfinite(float(g[0])) and float(g[0]) != 0


# --------------------------------------------------------------------------------------------
# the closed loop: PTCM, Table 2, the default family, float64 and float32
# --------------------------------------------------------------------------------------------
SEEDS = (0, 1, 2)
T = 5.0
LOOP = jq.SimConfig(duration=T, windows=((0.0, T), (2.0, T)))


@functools.cache
def closed_loop(dtype):
    """Metrics (kinds, seeds, ...) of PTCM on every kind: the general kinds as one batch of
    per-kind base scenarios (references padded and stacked, X(0) = start_state), the helix
    (the paper's scenario) on its own."""
    ctrl, params, sc = jq.make("ptcm", dtype=jnp.dtype(dtype).name)
    refs = [build(k, dtype) for k in GENERAL]
    g = len(refs)
    scs = jax.tree.map(lambda a: jnp.broadcast_to(a, (g, *a.shape)), sc)
    scs = scs._replace(reference=R.stack(refs), x0=jnp.stack([R.start_state(r) for r in refs]))
    gains = jax.tree.map(lambda a: jnp.broadcast_to(a, (g, *a.shape)), params.gains)
    kw = dict(family=jq.DisturbanceFamily(), cfg=LOOP)
    seeds = jnp.asarray(SEEDS)
    general = jq.evaluate(ctrl, params, sc, seeds, gains, scenario_sets=scs, **kw)
    helix = jq.evaluate(ctrl, params, sc, seeds, **kw)
    both = jax.tree.map(lambda h, o: np.concatenate([f64(h), f64(o)]), helix, general)
    return {k: both[k] for k in ("rmse", "max_abs", "chattering", "diverged")}


@pytest.mark.parametrize("dtype", [F64, F32], ids=["f64", "f32"])
def test_closed_loop_tracks_every_kind(dtype):
    m = closed_loop(dtype)
    assert not m["diverged"].any(), {k: m["diverged"][i] for i, k in enumerate(KINDS)}
    zxy = [0, 4, 5]
    for i, k in enumerate(KINDS):
        rms = m["rmse"][i, :, 1][:, zxy]  # window 2-5 s, after the start-up transient
        assert np.all(rms < 0.04), (k, rms)
        assert np.all(m["max_abs"][i, :, 0][:, zxy] < 0.3), (k, m["max_abs"][i, :, 0])


def test_float32_matches_float64_on_every_kind():
    """The issue's targets: tracking RMS within 2 %, chattering u2/u3 within 25 % (measured:
    ~1e-5 and ~3e-4)."""
    m32, m64 = closed_loop(F32), closed_loop(F64)
    for i, k in enumerate(KINDS):
        for w in (0, 1):
            np.testing.assert_allclose(
                m32["rmse"][i, :, w], m64["rmse"][i, :, w], rtol=0.02, err_msg=f"{k} rmse {w}"
            )
            np.testing.assert_allclose(
                m32["chattering"][i, :, w, 1:3], m64["chattering"][i, :, w, 1:3], rtol=0.25,
                err_msg=f"{k} chattering u2/u3 {w}",
            )  # fmt: skip


def test_shared_reference_batch_matches_per_lane_references():
    """One general reference for every pair is kept as one copy (a trailing lane axis of 1,
    :func:`~jaxquad.sim.batched.evaluate_pairs`): the same metrics as the per-pair copies
    of :func:`closed_loop` (float64; the padded reference there differs in the last bits)."""
    ctrl, params, sc = jq.make("ptcm", dtype="float64")
    i = GENERAL.index("lemniscate")
    ref = build("lemniscate", F64)
    sc = sc._replace(reference=ref, x0=R.start_state(ref))
    m = jq.evaluate(ctrl, params, sc, jnp.asarray(SEEDS), family=jq.DisturbanceFamily(), cfg=LOOP)
    want = closed_loop(F64)
    for key in ("rmse", "max_abs", "chattering"):
        np.testing.assert_allclose(f64(m[key][0]), want[key][1 + i], rtol=1e-8, err_msg=key)
    assert not np.asarray(m["diverged"]).any()


# --------------------------------------------------------------------------------------------
# the [reference] table
# --------------------------------------------------------------------------------------------
def test_default_and_explicit_helix_are_the_paper_scenario():
    """No table, a table without kind and ``kind = "helix"``: the paper's scenario, leaf for
    leaf, bit for bit (the committed default path)."""
    paper = jq.paper_scenario(F64)
    for data in ({}, {"reference": {}}, {"reference": {"kind": "helix"}}):
        cfg = parse_config({"sim": {"dtype": "float64"}} | data)
        assert cfg == load_config(None)
        sc = cfg.scenario()
        assert isinstance(sc.reference, R.HelixReference)
        for a, b in zip(jax.tree.leaves(sc), jax.tree.leaves(paper), strict=True):
            assert a.dtype == b.dtype
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


TABLES = {
    "hover": {"kind": "hover", "x": 0.5, "z": 2.0},
    "steps": {"kind": "steps", "points": PATH[:3], "times": [0, 1, 3], "blend": 1.5},
    "circle": {"kind": "circle", "radius": 1.5, "period": 8, "climb": 0.1, "clockwise": True},
    "lemniscate": {"kind": "lemniscate", "a": 2, "b": 1, "period": 12},
    "waypoints": {"kind": "waypoints", "points": PATH, "speed": 1.0},
    "waypoints_snap": {"kind": "waypoints", "points": PATH, "times": [0, 1, 2, 4], "order": "snap"},
}


@pytest.mark.parametrize("kind", list(TABLES))
def test_every_kind_builds_its_reference_and_start(kind):
    cfg = parse_config({"reference": TABLES[kind], "sim": {"dtype": "float64"}})
    sc = cfg.scenario()
    assert isinstance(sc.reference, R.PolyHarmonicReference)
    np.testing.assert_allclose(f64(sc.x0), f64(R.start_state(sc.reference)), atol=1e-15)
    pos, vel, _ = (f64(x) for x in R.reference(sc.reference, 0.0))
    np.testing.assert_allclose(f64(sc.x0[:6]) - pos, R.START_OFFSET, atol=1e-15)
    np.testing.assert_array_equal(f64(sc.x0[6:]), vel)
    # x0 given: those positions at rest
    x0 = [1.0, 0, 0, 0.1, 0.2, 0.3]
    sc = parse_config({"reference": TABLES[kind] | {"x0": x0}}).scenario()
    np.testing.assert_array_equal(f64(sc.x0), x0 + [0.0] * 6)


def test_file_kind_reads_relative_to_the_config(tmp_path):
    (tmp_path / "data").mkdir()
    write_csv(tmp_path / "data" / "m.csv", SAMPLE_T, sample_points(SAMPLE_T))
    toml = tmp_path / "c.toml"
    toml.write_text('[sim]\ndtype = "float64"\n[reference]\nkind = "file"\npath = "data/m.csv"\n')
    cfg = load_config(toml)
    assert cfg.reference.path == str((tmp_path / "data" / "m.csv").resolve())
    ref = cfg.scenario().reference
    want = R.sampled(SAMPLE_T, sample_points(SAMPLE_T), dtype=F64)
    for a, b in zip(ref, want, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_file_kind_in_sweep_tables_reads_relative_to_the_sweep_file(tmp_path):
    from jaxquad.sweep.config import load_sweep_config

    (tmp_path / "sw").mkdir()
    write_csv(tmp_path / "sw" / "m.csv", SAMPLE_T, sample_points(SAMPLE_T))
    toml = tmp_path / "sw" / "s.toml"
    toml.write_text(
        'controllers = ["ptcm"]\nseeds = 1\n[[parameters]]\nname = "reference"\n'
        'tables = [{kind = "file", path = "m.csv"}, {kind = "hover"}]\n'
    )
    cfg, _ = load_sweep_config(toml)  # the test runs from the repository root
    table = cfg.parameters[0].tables[0]
    assert (
        Path(table["path"]) == tmp_path / "sw" / "m.csv"
        and "path" not in cfg.parameters[0].tables[1]
    )
    ref = parse_config({"sim": {"dtype": "float64"}, "reference": table}).scenario().reference
    want = R.sampled(SAMPLE_T, sample_points(SAMPLE_T), dtype=F64)
    for a, b in zip(ref, want, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


BAD = {
    "unknown_kind": ({"kind": "spiral"}, "reference.kind", "helix, hover, steps"),
    "negative_period": ({"kind": "lemniscate", "period": -2.0}, "reference.period",
                        "greater than 0"),
    "zero_period": ({"kind": "circle", "period": 0}, "reference.period", "greater than 0"),
    "one_waypoint": ({"kind": "waypoints", "points": [[0, 0, 1, 0]], "speed": 1},
                     "reference.points", "at least 2"),
    "nan_waypoint": ({"kind": "waypoints", "points": [[0, 0, 1, 0], [1, 0, float("nan"), 0]],
                      "speed": 1}, "reference.points[1][2]", "finite"),
    "coincident_waypoints": ({"kind": "waypoints", "points": [PATH[0], PATH[0]], "speed": 1},
                             "reference.points", "coincide"),
    "waypoints_no_timing": ({"kind": "waypoints", "points": PATH}, "reference.speed", "times"),
    "waypoint_times": ({"kind": "waypoints", "points": PATH, "times": [0, 1, 1, 2]},
                       "reference.times", "strictly increasing"),
    "steps_blend": ({"kind": "steps", "points": PATH[:3], "times": [0, 1, 2], "blend": 1.5},
                    "reference.blend", "<= 1 s"),
    "steps_times_count": ({"kind": "steps", "points": PATH[:3], "times": [0, 1]},
                          "reference.times", "one entry per point"),
    "inf_helix": ({"z0": float("inf")}, "reference.z0", "finite"),
    "key_of_another_kind": ({"kind": "hover", "radius": 1.0}, "reference.radius", "Extra"),
    "missing_file": ({"kind": "file", "path": "nowhere.csv"}, "reference.path", "no such file"),
    "blend_under_two_steps": ({"kind": "steps", "points": PATH[:2], "times": [0, 1],
                               "blend": 1.5e-3}, "reference.blend", "sim.dt = 0.001 s"),
    "leg_under_a_step": ({"kind": "waypoints", "points": PATH, "times": [0, 1, 1.0005, 2]},
                         "reference.times", "leg 1 lasts 0.0005 s"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(BAD))
def test_bad_reference_tables_name_the_field(case):
    table, field, words = BAD[case]
    with pytest.raises(ConfigError) as err:
        parse_config({"reference": table})
    msg = str(err.value)
    assert msg.startswith(f"config field '{field}':"), msg
    assert words in msg, msg
    assert "\n" not in msg


CLI_BAD = {
    "negative_period": ('kind = "circle"\nperiod = -1.0\n', "reference.period"),
    "one_waypoint": ('kind = "waypoints"\nspeed = 1.0\npoints = [[0, 0, 1, 0]]\n',
                     "reference.points"),
    "nan_value": ('kind = "hover"\nz = nan\n', "reference.z"),
    "unknown_kind": ('kind = "spiral"\n', "reference.kind"),
    "non_monotone_file": ('kind = "file"\npath = "m.csv"\n', "rows 2 and 3"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(CLI_BAD))
def test_simulate_bad_reference_exits_2(case, tmp_path, capsys):
    t = np.arange(6.0)
    t[3] = 1.5
    write_csv(tmp_path / "m.csv", t, np.zeros((6, 4)))
    text, field = CLI_BAD[case]
    (tmp_path / "c.toml").write_text("[reference]\n" + text)
    before = sorted(tmp_path.rglob("*"))
    rc = main(["simulate", "--config", str(tmp_path / "c.toml"), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("jaxquad: error: config field 'reference.") and err.count("\n") == 1
    assert field in err, err
    assert sorted(tmp_path.rglob("*")) == before  # nothing written


def test_bench_reference_option(tmp_path, capsys):
    """``jaxquad bench --reference``: a non-helix mission end to end (tiny), an unknown one
    exit 2 naming the option and the kinds."""
    out = tmp_path / "bench.json"
    argv = ["bench", "--controllers", "cmtc", "--batches", "4", "--lanes", "2", "--steps", "5"]
    argv += ["--repeats", "1", "--devices", "1", "--reference", "waypoints", "--json", str(out)]
    assert main(argv) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [r["reference"] for r in rows] == ["waypoints"] and rows[0]["env_steps_per_s"] > 0
    capsys.readouterr()
    assert main(["bench", "--reference", "helix,spiral"]) == 2
    err = capsys.readouterr().err
    assert "--reference" in err and "'spiral'" in err and "lemniscate" in err
