"""Families of references drawn from a seed: a mission per run (issue 29).

A :class:`ReferenceFamily` is a kind and its structure (static: the pytree's aux data, so
they key compiled programs) and, per parameter of the kind, a range ``(low, high)`` (a
traced (2,) array: a new range never recompiles). :func:`draw` turns a ``jax.random`` key
into one reference of the kind, every parameter ``U(low, high)`` (fixed where low = high):

* ``helix`` -> the closed-form :class:`~jaxquad.plant.references.helix.HelixReference`:
  ``z0, climb, radius, omega, psi``;
* ``hover``: ``x, y, z, psi``;
* ``circle``: ``center_x, center_y, radius, period, z0, climb, psi, yaw_rate, phase``,
  ``clockwise`` static;
* ``lemniscate``: ``center_x, center_y, a, b, period, z0, climb, psi, yaw_rate``;
* ``waypoints``: ``n_points`` (static) points drawn in the box ``x, y, z, psi``, joined
  by minimum-jerk rest-to-rest legs (:func:`legs`) whose durations respect the limits
  ``speed`` (m/s), ``accel`` (m/s^2) and ``yaw_rate`` (rad/s), at least ``min_leg`` s
  (:func:`leg_times`).

Each parameter draws from ``fold_in(key, crc32(name))`` (float32 uniform bits cast to the
ranges' dtype, as :mod:`jaxquad.plant.family` does), so a draw is a pure function of the
family and the key: the same in any batch, and one parameter's draw does not move when
another's range changes. :func:`jaxquad.plant.family.sample_scenario` draws the reference
of a scenario whose ``reference`` is a family from ``fold_in(key, REFERENCE_TAG)``, and,
with ``flying_start``, X(0) = :func:`~jaxquad.plant.references.start_state` of the drawn
mission.
"""

from __future__ import annotations

import dataclasses
import math
import zlib

import jax
import jax.numpy as jnp
from jax import Array

from jaxquad.numerics.fusion import materialize
from jaxquad.plant.references.general import PolyHarmonicReference
from jaxquad.plant.references.helix import HelixReference
from jaxquad.plant.references.kinds import (
    MIN_JERK,
    MIN_JERK_MID,
    axes_of_points,
    circle,
    hover,
    lemniscate,
)

__all__ = [
    "ReferenceFamily", "reference_family", "draw", "legs", "leg_times", "check_ranges",
    "FamilyError", "SPECS", "BOUNDS", "REFERENCE_TAG", "PEAK_SPEED", "PEAK_ACCEL",
]  # fmt: skip

#: the ``fold_in`` tag of the reference draw in a scenario's key (the disturbance family's
#: components use 1..6, :mod:`jaxquad.plant.family`)
REFERENCE_TAG = 7
#: peak speed and acceleration of a minimum-jerk rest-to-rest leg of length d and duration
#: T, in units of d / T and d / T^2: s'(1/2) = 15/8 and max s'' = 10 / sqrt(3)
PEAK_SPEED = 15 / 8
PEAK_ACCEL = 10 / math.sqrt(3)

#: every kind's parameters and their defaults (a number: fixed; a pair: a range)
SPECS = {
    "helix": {"z0": 0.5, "climb": 1 / 7, "radius": 2.0, "omega": math.pi / 20, "psi": 0.0},
    "hover": {"x": 0.0, "y": 0.0, "z": 1.0, "psi": 0.0},
    "circle": {"center_x": 0.0, "center_y": 0.0, "radius": 2.0, "period": 40.0, "z0": 0.5,
               "climb": 0.0, "psi": 0.0, "yaw_rate": 0.0, "phase": 0.0},
    "lemniscate": {"center_x": 0.0, "center_y": 0.0, "a": 2.0, "b": 2.0, "period": 40.0,
                   "z0": 0.5, "climb": 0.0, "psi": 0.0, "yaw_rate": 0.0},
    "waypoints": {"x": (-2.0, 2.0), "y": (-2.0, 2.0), "z": (0.5, 2.5), "psi": (0.0, 0.0),
                  "speed": 1.0, "accel": 2.0, "yaw_rate": 0.5, "min_leg": 1.0},
}  # fmt: skip
#: lower bounds of the ranges: ``(">=" or ">", bound)`` per kind and parameter
BOUNDS = {
    "helix": {"radius": (">=", 0.0)},
    "circle": {"radius": (">=", 0.0), "period": (">", 0.0)},
    "lemniscate": {"a": (">=", 0.0), "b": (">=", 0.0), "period": (">", 0.0)},
    "waypoints": {"speed": (">", 0.0), "accel": (">", 0.0), "yaw_rate": (">", 0.0),
                  "min_leg": (">", 0.0)},
}  # fmt: skip


class FamilyError(ValueError):
    """A bad range: ``field`` names the parameter (the configuration prefixes its section)."""

    def __init__(self, field: str, msg: str):
        super().__init__(f"{field}: {msg}")
        self.field, self.msg = field, msg


@dataclasses.dataclass(frozen=True)
class ReferenceFamily:
    """Seeded missions of one ``kind`` (:data:`SPECS`).

    ``ranges`` {parameter: (2,) array ``[low, high]``} (traced leaves, one dtype); static:
    ``kind``, ``n_points`` (waypoints per mission), ``clockwise`` (circle) and
    ``flying_start`` (X(0) = the drawn mission's X_d(0) + ``START_OFFSET`` with its rates;
    else the scenario's ``x0``). Build it with :func:`reference_family`.
    """

    ranges: dict
    kind: str = dataclasses.field(default="lemniscate", metadata=dict(static=True))
    n_points: int = dataclasses.field(default=0, metadata=dict(static=True))
    clockwise: bool = dataclasses.field(default=False, metadata=dict(static=True))
    flying_start: bool = dataclasses.field(default=True, metadata=dict(static=True))


jax.tree_util.register_dataclass(
    ReferenceFamily,
    data_fields=["ranges"],
    meta_fields=["kind", "n_points", "clockwise", "flying_start"],
)


def _pair(name: str, v) -> tuple[float, float]:
    if isinstance(v, int | float) and not isinstance(v, bool):
        return float(v), float(v)
    try:
        lo, hi = (float(x) for x in v)
    except (TypeError, ValueError):
        raise FamilyError(name, f"must be a number or a [low, high] pair, got {v!r}") from None
    return lo, hi


def check_ranges(kind: str, ranges: dict, n_points: int = 0, dt: float | None = None) -> None:
    """:class:`FamilyError` naming the parameter unless every range of ``kind`` is finite,
    ``low <= high`` and ``low`` within the kind's bound (:data:`BOUNDS`); waypoints need
    ``n_points >= 2`` and, given the step ``dt``, ``min_leg >= 2 dt`` (each half of a leg
    one step at least). ``ranges`` {parameter: (low, high)} (Python floats)."""
    if kind not in SPECS:
        raise FamilyError("kind", f"no family of kind {kind!r} (families: {', '.join(SPECS)})")
    for name, (lo, hi) in ranges.items():
        if name not in SPECS[kind]:
            raise FamilyError(name, f"not a parameter of a {kind} family {tuple(SPECS[kind])}")
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise FamilyError(name, f"must be finite, got [{lo:g}, {hi:g}]")
        if lo > hi:
            raise FamilyError(name, f"empty range: need low <= high, got [{lo:g}, {hi:g}]")
        op, bound = BOUNDS.get(kind, {}).get(name, (None, None))
        if (op == ">=" and lo < bound) or (op == ">" and lo <= bound):
            raise FamilyError(name, f"low must be {op} {bound:g}, got [{lo:g}, {hi:g}]")
    if kind == "waypoints":
        if n_points < 2:
            raise FamilyError("n_points", f"must be >= 2, got {n_points}")
        if dt is not None and ranges["min_leg"][0] < 2 * dt:
            raise FamilyError(
                "min_leg", f"low must be >= 2 sim.dt = {2 * dt:g} s (each half of a leg one "
                f"step at least), got {ranges['min_leg'][0]:g}"
            )  # fmt: skip


def reference_family(
    kind: str,
    *,
    n_points: int = 4,
    clockwise: bool = False,
    flying_start: bool = True,
    dtype=jnp.float32,
    **ranges,
) -> ReferenceFamily:
    """A :class:`ReferenceFamily` of ``kind``: every parameter of :data:`SPECS` a number
    (fixed) or a ``(low, high)`` pair, defaults the kind's (``[reference]`` table,
    ``docs/configuration.md``). ``n_points``: waypoints per mission (waypoints only).
    :class:`FamilyError` naming the parameter for a bad range (:func:`check_ranges`)."""
    if kind not in SPECS:
        raise FamilyError("kind", f"no family of kind {kind!r} (families: {', '.join(SPECS)})")
    unknown = set(ranges) - set(SPECS[kind])
    if unknown:
        name = sorted(unknown)[0]
        raise FamilyError(name, f"not a parameter of a {kind} family {tuple(SPECS[kind])}")
    pairs = {k: _pair(k, ranges.get(k, v)) for k, v in SPECS[kind].items()}
    check_ranges(kind, pairs, n_points if kind == "waypoints" else 0)
    return ReferenceFamily(
        ranges={k: jnp.asarray(v, dtype) for k, v in pairs.items()},
        kind=kind,
        n_points=n_points if kind == "waypoints" else 0,
        clockwise=bool(clockwise) if kind == "circle" else False,
        flying_start=bool(flying_start),
    )


def _tag(name: str) -> int:
    return zlib.crc32(name.encode()) & 0x7FFFFFFF


def _uniform(key: Array, lohi: Array, shape=()) -> Array:
    """``U(low, high)`` in the dtype of ``lohi`` (2,), from float32 bits; exactly ``low``
    where ``low = high``. The product is stored before the sum (:func:`materialize`), so
    no program fuses the two into one multiply-add: the same bits in every program."""
    u = jax.random.uniform(key, shape, jnp.float32).astype(lohi.dtype)
    return lohi[0] + materialize((lohi[1] - lohi[0]) * u)


def leg_times(points: Array, speed, accel, yaw_rate, min_leg) -> Array:
    """Durations (n - 1,) of minimum-jerk rest-to-rest legs between ``points`` (4, n) (axes
    z, psi, x, y): the shortest within the peak speed ``PEAK_SPEED d / T <= speed`` and
    acceleration ``PEAK_ACCEL d / T^2 <= accel`` (d the leg's length), yaw rate
    ``PEAK_SPEED |dpsi| / T <= yaw_rate``, and at least ``min_leg``."""
    d = jnp.diff(points, axis=1)
    sq = [materialize(d[i] * d[i]) for i in (0, 2, 3)]  # no multiply-add: see _uniform
    d2 = (sq[0] + sq[1]) + sq[2]
    dist = jnp.sqrt(jnp.where(d2 > 0, d2, 1.0)) * (d2 > 0)  # a finite gradient at d = 0
    t = jnp.maximum(PEAK_SPEED * dist / speed, PEAK_SPEED * jnp.abs(d[1]) / yaw_rate)
    t = jnp.maximum(t, jnp.sqrt(PEAK_ACCEL * dist / accel))
    return jnp.maximum(t, min_leg)


def legs(points: Array, durations: Array) -> PolyHarmonicReference:
    """Rest-to-rest minimum-jerk legs through ``points`` (4, n) (axes z, psi, x, y) from
    t = 0, leg k lasting ``durations[k]``: ``p_k + (p_k+1 - p_k) s((t - t_k) / T_k)`` with
    the quintic blend of :data:`~jaxquad.plant.references.kinds.MIN_JERK` (each leg two
    segments: its second half expanded at its midpoint), then holding the last point:
    2n - 1 segments of degree 5, C2 (at rest at every waypoint)."""
    dtype = points.dtype
    tau = durations
    delta = points[:, 1:] - points[:, :-1]  # (4, n - 1)

    def half(taylor):  # (4, n - 1, 6): p_k + delta s, derivatives in t
        rest = [delta * (s / tau**j) for j, s in enumerate(taylor) if j]
        return jnp.stack([points[:, :-1] + taylor[0] * delta] + rest, axis=-1)

    n1 = durations.shape[0]
    both = jnp.stack([half(MIN_JERK), half(MIN_JERK_MID)], axis=2).reshape(4, 2 * n1, 6)
    last = jnp.concatenate([points[:, -1:, None], jnp.zeros((4, 1, 5), dtype)], axis=-1)
    knots, start = [], jnp.zeros((), dtype)
    for k in range(n1):  # a running sum in a fixed order (not a cumsum's)
        knots += [start, start + 0.5 * tau[k]]
        start = start + tau[k]
    knots = jnp.stack(knots + [start])
    h = jnp.zeros((0,), dtype)
    zero = jnp.zeros((4, 0), dtype)
    return PolyHarmonicReference(knots, jnp.concatenate([both, last], axis=1), h, zero, zero)


def draw(family: ReferenceFamily, key: Array):
    """One mission of ``family`` (unbatched leaves) from the typed ``key``: a
    :class:`HelixReference` (helix) or a :class:`PolyHarmonicReference`, in the ranges'
    dtype."""
    r, kind = family.ranges, family.kind
    dtype = next(iter(r.values())).dtype
    box = ("x", "y", "z", "psi") if kind == "waypoints" else ()
    v = {k: _uniform(jax.random.fold_in(key, _tag(k)), a) for k, a in r.items() if k not in box}
    if kind == "helix":
        return HelixReference(v["z0"], v["climb"], v["radius"], v["omega"], v["psi"])
    if kind == "hover":
        return hover(v["x"], v["y"], v["z"], v["psi"], dtype=dtype)
    center = (v.pop("center_x", 0.0), v.pop("center_y", 0.0))
    if kind == "circle":
        return circle(center, **v, clockwise=family.clockwise, dtype=dtype)
    if kind == "lemniscate":
        return lemniscate(center, **v, dtype=dtype)
    if kind == "waypoints":
        n = family.n_points
        p = [_uniform(jax.random.fold_in(key, _tag(a)), r[a], (n,)) for a in box]
        p = axes_of_points(jnp.stack(p, axis=1))  # (n, 4) [x, y, z, psi] -> (4, n)
        return legs(p, leg_times(p, v["speed"], v["accel"], v["yaw_rate"], v["min_leg"]))
    raise ValueError(f"draw: unknown family kind {kind!r}")
