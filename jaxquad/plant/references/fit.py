"""References fitted in NumPy (float64) at build time and evaluated in JAX: a minimum-jerk or
minimum-snap path through waypoints, and a C2 cubic spline through sampled points (a CSV or
NPZ file). Each returns a :class:`~jaxquad.plant.references.general.PolyHarmonicReference`;
bad input raises ``ValueError`` naming the problem.

Points are ``[x, y, z, psi]`` (m, m, m, rad); times in s.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jaxquad.plant.references.general import PolyHarmonicReference

__all__ = [
    "waypoints", "segment_times", "sampled", "read_samples", "check_samples", "COLUMNS", "ORDERS",
]  # fmt: skip

#: the columns of a sampled trajectory
COLUMNS = ("t", "x", "y", "z", "psi")
#: the derivative a waypoint path minimises the integral of the square of, and its order r
ORDERS = {"jerk": 3, "snap": 4}


def _axes(p: np.ndarray) -> np.ndarray:
    """``(n, 4)`` ``[x, y, z, psi]`` -> ``(4, n)`` in the axis order z, psi, x, y."""
    return p[:, [2, 3, 0, 1]].T


def _tree(knots, coef, dtype) -> PolyHarmonicReference:
    a = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    return PolyHarmonicReference(a(knots), a(coef), a(np.zeros(0)), a(np.zeros((4, 0))),
                                 a(np.zeros((4, 0))))  # fmt: skip


def segment_times(points, speed: float, yaw_rate: float) -> np.ndarray:
    """Durations (n - 1,) of the legs: ``max(|dx, dy, dz| / speed, |dpsi| / yaw_rate)``."""
    p = np.asarray(points, np.float64)
    d = np.diff(p, axis=0)
    out = np.maximum(np.linalg.norm(d[:, :3], axis=1) / speed, np.abs(d[:, 3]) / yaw_rate)
    if np.any(out <= 0):
        k = int(np.argmax(out <= 0))
        raise ValueError(f"waypoints {k} and {k + 1} coincide (give times instead of a speed)")
    return out


def _min_derivative(w: np.ndarray, dur: np.ndarray, r: int) -> np.ndarray:
    """Taylor coefficients (A, n, 2r) of the piecewise polynomial of degree 2r - 1 through the
    points ``w`` (A, n + 1) with leg durations ``dur`` (n,) that minimises the integral of
    the squared r-th derivative: at rest (derivatives 1..r-1 zero) at both ends, continuous
    derivatives 1..2r-2 at the inner waypoints (the optimum's conditions). Solved on the
    local time u = (t - t_k) / T_k in [0, 1]."""
    n, d1 = dur.shape[0], 2 * r
    fact = np.array([math.factorial(j) for j in range(d1)], np.float64)

    def row(m, u):  # m-th derivative in u of the monomials u^j at u (0 or 1)
        out = np.zeros(d1)
        for j in range(m, d1):
            out[j] = fact[j] / fact[j - m] * u ** (j - m)
        return out

    rows, rhs = [], []

    def eq(parts, b):
        a = np.zeros(n * d1)
        for k, v in parts:
            a[k * d1 : (k + 1) * d1] += v
        rows.append(a)
        rhs.append(b)

    zero = np.zeros(w.shape[0])
    for k in range(n):
        eq([(k, row(0, 0.0))], w[:, k])
        eq([(k, row(0, 1.0))], w[:, k + 1])
    for m in range(1, r):
        eq([(0, row(m, 0.0))], zero)
        eq([(n - 1, row(m, 1.0))], zero)
    for k in range(n - 1):
        for m in range(1, d1 - 1):
            eq([(k, row(m, 1.0) / dur[k] ** m), (k + 1, -row(m, 0.0) / dur[k + 1] ** m)], zero)
    a = np.linalg.solve(np.array(rows), np.array(rhs))  # (n * 2r, A)
    a = a.reshape(n, d1, -1).transpose(2, 0, 1)  # monomial coefficients in u
    return a * fact / dur[None, :, None] ** np.arange(d1)  # p^(j)(t_k) = j! a_j / T^j


def waypoints(
    points, times=None, speed=None, yaw_rate=0.5, order="jerk", dtype=jnp.float32
) -> PolyHarmonicReference:
    """A path through ``points`` (n >= 2, 4), at rest at the first and the last, minimising
    the integral of the squared jerk (``order="jerk"``: quintic legs, C4) or snap
    (``"snap"``: degree 7, C6). ``times`` (n,) strictly increasing: when each point is
    passed; else from the start at t = 0, leg durations from ``speed`` (m/s, the mean speed
    of a leg) and ``yaw_rate`` (rad/s, :func:`segment_times`). Holds the first point before
    and the last after: n + 1 segments."""
    p = np.asarray(points, np.float64)
    if p.ndim != 2 or p.shape[0] < 2 or p.shape[1] != 4 or not np.all(np.isfinite(p)):
        raise ValueError(f"waypoints must be at least 2 finite [x, y, z, psi], got shape {p.shape}")
    if order not in ORDERS:
        raise ValueError(f"order must be one of {tuple(ORDERS)}, got {order!r}")
    if times is None:
        if speed is None or not speed > 0 or not yaw_rate > 0:
            raise ValueError("waypoints need times, or speed > 0 and yaw_rate > 0")
        times = np.concatenate([[0.0], np.cumsum(segment_times(p, speed, yaw_rate))])
    times = np.asarray(times, np.float64)
    if times.shape != (p.shape[0],) or not np.all(np.diff(times) > 0):
        raise ValueError("waypoint times must be strictly increasing, one per waypoint")
    w = _axes(p)
    path = _min_derivative(w, np.diff(times), ORDERS[order])  # (4, n - 1, 2r)
    d1 = path.shape[2]
    hold = lambda q: np.concatenate([q[:, None, None], np.zeros((4, 1, d1 - 1))], -1)  # noqa: E731
    coef = np.concatenate([hold(w[:, 0]), path, hold(w[:, -1])], axis=1)
    return _tree(np.concatenate([times[:1], times]), coef, dtype)


def sampled(t, points, dtype=jnp.float32) -> PolyHarmonicReference:
    """The natural cubic spline (C2) through the samples ``points`` (N >= 2, 4) at the
    strictly increasing times ``t`` (N,); before the first sample and after the last the
    reference goes on at constant velocity (the spline's second derivative is zero at its
    natural ends, so X_d'' stays continuous). N + 1 segments of degree 3."""
    t, p = np.asarray(t, np.float64), np.asarray(points, np.float64)
    check_samples(t, p, "sampled")
    h = np.diff(t)
    y = _axes(p)  # (4, N)
    n = t.shape[0]
    m = np.zeros((4, n))  # second derivatives at the samples; natural ends: m = 0
    if n > 2:
        from scipy.linalg import solve_banded  # not at import: ``import jaxquad`` stays light

        ab = np.zeros((3, n - 2))
        ab[0, 1:] = h[1:-1]
        ab[1] = 2 * (h[:-1] + h[1:])
        ab[2, :-1] = h[1:-1]
        slope = np.diff(y, axis=1) / h
        m[:, 1:-1] = solve_banded((1, 1), ab, 6 * np.diff(slope, axis=1).T).T
    c1 = np.diff(y, axis=1) / h - h * (2 * m[:, :-1] + m[:, 1:]) / 6
    c3 = np.diff(m, axis=1) / h
    cubic = np.stack([y[:, :-1], c1, m[:, :-1], c3], axis=-1)  # (4, N - 1, 4)
    v_end = c1[:, -1] + m[:, -2] * h[-1] + c3[:, -1] * h[-1] ** 2 / 2
    line = lambda q, v: np.stack([q, v, 0 * q, 0 * q], -1)[:, None]  # noqa: E731
    coef = np.concatenate([line(y[:, 0], c1[:, 0]), cubic, line(y[:, -1], v_end)], axis=1)
    return _tree(np.concatenate([t[:1], t]), coef, dtype)


def check_samples(t: np.ndarray, p: np.ndarray, where: str) -> None:
    """``ValueError`` (prefixed ``where``) unless ``t`` (N >= 2,) is finite and strictly
    increasing and ``p`` (N, 4) finite; the message names the column and the row."""
    if t.ndim != 1 or t.shape[0] < 2 or p.shape != (t.shape[0], 4):
        raise ValueError(f"{where}: need N >= 2 times and (N, 4) points, got {t.shape}, {p.shape}")
    for k, c in enumerate(COLUMNS):
        col = t if k == 0 else p[:, k - 1]
        if not np.all(np.isfinite(col)):
            row = int(np.argmax(~np.isfinite(col)))
            raise ValueError(f"{where}: column {c!r} is not finite at row {row} ({col[row]})")
    h = np.diff(t)
    if not np.all(h > 0):
        k = int(np.argmax(h <= 0))
        raise ValueError(
            f"{where}: the time column 't' must be strictly increasing (rows {k} and {k + 1}: "
            f"{t[k]:g}, {t[k + 1]:g})"
        )


def read_samples(path) -> tuple[np.ndarray, np.ndarray]:
    """``(t (N,), points (N, 4))`` from a CSV file with a header naming the columns t, x, y,
    z, psi (any order, more columns ignored; lines starting with ``#`` skipped) or an NPZ file
    with those arrays. ``ValueError`` naming the file (and the column and row) unless there
    are at least 2 rows, every value is finite and ``t`` is strictly increasing."""
    path = Path(path)
    if path.suffix.lower() == ".npz":
        with np.load(path) as z:
            missing = [c for c in COLUMNS if c not in z.files]
            if missing:
                raise ValueError(f"{path}: missing arrays {missing} (needs {list(COLUMNS)})")
            cols = {c: np.asarray(z[c], np.float64).reshape(-1) for c in COLUMNS}
    else:
        with open(path, newline="") as f:
            rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
        if not rows:
            raise ValueError(f"{path}: empty file")
        head = [h.strip() for h in rows[0]]
        missing = [c for c in COLUMNS if c not in head]
        if missing:
            raise ValueError(f"{path}: missing columns {missing} (header needs {list(COLUMNS)})")
        try:
            data = np.array([[float(v) for v in r] for r in rows[1:]], np.float64)
        except ValueError as err:
            raise ValueError(f"{path}: not a number ({err})") from None
        if data.ndim != 2 or data.shape[1] != len(head):
            raise ValueError(f"{path}: every row needs {len(head)} values")
        cols = {c: data[:, head.index(c)] for c in COLUMNS}
    if len({a.shape for a in cols.values()}) != 1:
        raise ValueError(f"{path}: the columns have different lengths")
    t, p = cols["t"], np.stack([cols[c] for c in COLUMNS[1:]], axis=1)
    check_samples(t, p, str(path))
    return t, p
