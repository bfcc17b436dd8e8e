"""The ``[reference]`` table: which trajectory a rollout tracks, validated, and its pytree.

``kind`` picks the model (no table, or no ``kind``: the Section 5 helix, whose keys are the
ones this table always had); every other key is that kind's parameter, checked as the
schema checks everything (unknown keys are errors, every number finite, ranges named in
the message). Points are ``[x, y, z, psi]`` (m, m, m, rad), times in s. ``x0`` (the six
positions of X(0), zero rates) defaults to the paper's X(0) for the helix and, for every
other kind, to the reference's own X_d(0) plus the paper's initial offset
(:data:`START_OFFSET`) with the reference's rates (:func:`initial_state`), so each mission
starts as far off its reference as Section 5 does. Every segment of a path lasts at least
``sim.dt`` (:func:`check_step`).

``family = true`` makes the table a family of missions
(:class:`~jaxquad.plant.references.ReferenceFamily`) of the kinds helix, hover, circle,
lemniscate or waypoints (random points in a box): every number may then be a ``[low,
high]`` range, drawn ``U(low, high)`` per seed; without ``x0`` each run starts at its
drawn mission's X_d(0) + :data:`START_OFFSET` with its rates.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

import jax.numpy as jnp
import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationInfo,
    model_validator,
)

from jaxquad.plant import references as refs
from jaxquad.plant.reference import INITIAL_X

__all__ = [
    "ReferenceSection", "KINDS", "FAMILY_KINDS", "START_OFFSET", "build", "check_kind",
    "check_step", "initial_state", "is_family", "numeric_keys",
]  # fmt: skip

Finite = Annotated[float, Field(allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Vec6 = Annotated[list[Finite], Field(min_length=6, max_length=6)]
Point = Annotated[list[Finite], Field(min_length=4, max_length=4)]  # [x, y, z, psi]
Points = Annotated[list[Point], Field(min_length=2)]
XY = Annotated[list[Finite], Field(min_length=2, max_length=2)]
Range = Annotated[list[Finite], Field(min_length=2, max_length=2)]  # [low, high]
Value = Finite | Range  # a family's parameter: fixed, or drawn U(low, high) per seed
XYValue = Annotated[list[Value], Field(min_length=2, max_length=2)]
SPECS = refs.family.SPECS

START_OFFSET = refs.START_OFFSET


def _error(field: str, msg: str) -> ValueError:
    return ValueError(f"config field 'reference.{field}': {msg}")


def _increasing(name: str, times: list[float]) -> None:
    for k in range(len(times) - 1):
        if not times[k + 1] > times[k]:
            raise _error(name, f"must be strictly increasing (entries {k} and {k + 1})")


class _Kind(BaseModel):
    model_config = ConfigDict(extra="forbid")
    family: Literal[False] = Field(False, exclude=True)  # dumped only by the families
    x0: Vec6 | None = None  # None: X_d(0) + START_OFFSET


class HelixSection(_Kind):
    """Section 5: ``z = z0 + climb t``, ``psi = psi``, ``x = r cos(omega t)``,
    ``y = r sin(omega t)``."""

    kind: Literal["helix"] = "helix"
    z0: Finite = 0.5
    climb: Finite = 1 / 7
    radius: NonNeg = 2.0
    omega: Finite = math.pi / 20
    psi: Finite = 0.0
    x0: Vec6 = list(INITIAL_X)


class HoverSection(_Kind):
    """Hold ``(x, y, z)`` at yaw ``psi``."""

    kind: Literal["hover"]
    x: Finite = 0.0
    y: Finite = 0.0
    z: Finite = 1.0
    psi: Finite = 0.0


class StepsSection(_Kind):
    """Set-points ``points`` commanded at ``times`` (the first from the start), each reached
    by a minimum-jerk blend of ``blend`` s."""

    kind: Literal["steps"]
    points: Points
    times: Annotated[list[Finite], Field(min_length=2)]
    blend: Pos = 2.0

    @model_validator(mode="after")
    def _check(self):
        if len(self.times) != len(self.points):
            raise _error("times", f"needs one entry per point ({len(self.points)})")
        _increasing("times", self.times)
        gaps = np.diff(self.times[1:])
        if gaps.size and self.blend > gaps.min():
            raise _error(
                "blend", f"must be <= {gaps.min():g} s (the shortest gap of times[1:]): a "
                "blend must end before the next set-point is commanded"
            )  # fmt: skip
        return self


class CircleSection(_Kind):
    """``x = cx + r cos(w t + phase)``, ``y = cy + r sin(w t + phase)``, ``w = 2 pi / period``
    (clockwise: minus), ``z = z0 + climb t`` (a helix if ``climb != 0``), ``psi = psi +
    yaw_rate t``."""

    kind: Literal["circle"]
    center: XY = [0.0, 0.0]
    radius: NonNeg = 2.0
    period: Pos = 40.0
    z0: Finite = 0.5
    climb: Finite = 0.0
    psi: Finite = 0.0
    yaw_rate: Finite = 0.0
    phase: Finite = 0.0
    clockwise: bool = False


class LemniscateSection(_Kind):
    """Gerono's figure-eight: ``x = cx + a sin(w t)``, ``y = cy + (b / 2) sin(2 w t)``,
    ``w = 2 pi / period``, ``z = z0 + climb t``, ``psi = psi + yaw_rate t``."""

    kind: Literal["lemniscate"]
    center: XY = [0.0, 0.0]
    a: NonNeg = 2.0
    b: NonNeg = 2.0
    period: Pos = 40.0
    z0: Finite = 0.5
    climb: Finite = 0.0
    psi: Finite = 0.0
    yaw_rate: Finite = 0.0


class WaypointsSection(_Kind):
    """A minimum-jerk (or -snap) path through ``points``, at rest at both ends, passing
    point i at ``times[i]``, or from t = 0 with leg durations from ``speed`` and
    ``yaw_rate``."""

    kind: Literal["waypoints"]
    points: Points
    times: list[Finite] | None = None
    speed: Pos | None = None
    yaw_rate: Pos = 0.5
    order: Literal["jerk", "snap"] = "jerk"

    @model_validator(mode="after")
    def _check(self):
        if self.times is None and self.speed is None:
            raise _error("speed", "give times (one per point) or a speed > 0 (m/s)")
        if self.times is not None and self.speed is not None:
            raise _error("speed", "give times or a speed, not both")
        if self.times is not None:
            if len(self.times) != len(self.points):
                raise _error("times", f"needs one entry per point ({len(self.points)})")
            _increasing("times", self.times)
        else:
            try:
                refs.fit.segment_times(self.points, self.speed, self.yaw_rate)
            except ValueError as err:
                raise _error("points", str(err)) from None
        return self


class FileSection(_Kind):
    """Samples ``t, x, y, z, psi`` from a CSV (header row naming the columns) or NPZ file,
    through a C2 cubic spline; ``path`` relative to the configuration file's folder (to the
    working directory when the configuration does not come from a file)."""

    kind: Literal["file"]
    path: str

    @model_validator(mode="after")
    def _check(self, info: ValidationInfo):
        root = (info.context or {}).get("root")
        p = Path(self.path).expanduser()
        if not p.is_absolute() and root is not None:
            p = Path(root) / p
        if not p.is_file():
            raise _error("path", f"no such file: {p}")
        try:
            refs.read_samples(p)
        except (ValueError, OSError) as err:
            raise _error("path", str(err)) from None
        self.path = str(p.resolve())
        return self


def _pair(v) -> tuple[float, float]:
    return (float(v[0]), float(v[1])) if isinstance(v, list) else (float(v), float(v))


class _Family(_Kind):
    """A family of missions (``family = true``): every number fixed or a ``[low, high]``
    range drawn per seed (:mod:`jaxquad.plant.references.family`)."""

    family: Literal[True]

    def ranges(self) -> dict[str, tuple[float, float]]:
        """{parameter of :data:`SPECS`: (low, high)} (``center`` -> center_x, center_y)."""
        out = {}
        for name in SPECS[self.kind]:
            if name in ("center_x", "center_y"):
                out[name] = _pair(self.center[name == "center_y"])
            else:
                out[name] = _pair(getattr(self, name))
        return out

    @model_validator(mode="after")
    def _check(self):
        try:
            refs.family.check_ranges(self.kind, self.ranges(), getattr(self, "n_points", 0))
        except refs.family.FamilyError as err:
            raise _error(_field_name(err.field), err.msg) from None
        return self


def _field_name(name: str) -> str:
    return {"center_x": "center[0]", "center_y": "center[1]"}.get(name, name)


def _spec(kind, name):
    v = SPECS[kind][name]
    return list(v) if isinstance(v, tuple) else v


class HelixFamily(_Family):
    """Helices ``z = z0 + climb t``, ``x, y = radius (cos, sin)(omega t)``, drawn per seed."""

    kind: Literal["helix"] = "helix"
    z0: Value = _spec("helix", "z0")
    climb: Value = _spec("helix", "climb")
    radius: Value = _spec("helix", "radius")
    omega: Value = _spec("helix", "omega")
    psi: Value = _spec("helix", "psi")


class HoverFamily(_Family):
    """Hover points drawn per seed."""

    kind: Literal["hover"]
    x: Value = _spec("hover", "x")
    y: Value = _spec("hover", "y")
    z: Value = _spec("hover", "z")
    psi: Value = _spec("hover", "psi")


class CircleFamily(_Family):
    """Circles / helices with yaw rate drawn per seed (``clockwise`` fixed)."""

    kind: Literal["circle"]
    center: XYValue = [0.0, 0.0]
    radius: Value = _spec("circle", "radius")
    period: Value = _spec("circle", "period")
    z0: Value = _spec("circle", "z0")
    climb: Value = _spec("circle", "climb")
    psi: Value = _spec("circle", "psi")
    yaw_rate: Value = _spec("circle", "yaw_rate")
    phase: Value = _spec("circle", "phase")
    clockwise: bool = False


class LemniscateFamily(_Family):
    """Figure-eights drawn per seed."""

    kind: Literal["lemniscate"]
    center: XYValue = [0.0, 0.0]
    a: Value = _spec("lemniscate", "a")
    b: Value = _spec("lemniscate", "b")
    period: Value = _spec("lemniscate", "period")
    z0: Value = _spec("lemniscate", "z0")
    climb: Value = _spec("lemniscate", "climb")
    psi: Value = _spec("lemniscate", "psi")
    yaw_rate: Value = _spec("lemniscate", "yaw_rate")


class WaypointsFamily(_Family):
    """``n_points`` waypoints drawn in the box ``x, y, z, psi``, joined by minimum-jerk
    rest-to-rest legs within the limits ``speed`` (m/s), ``accel`` (m/s^2) and
    ``yaw_rate`` (rad/s), each leg at least ``min_leg`` s."""

    kind: Literal["waypoints"]
    n_points: Annotated[int, Field(ge=2, le=64)] = 4
    x: Value = _spec("waypoints", "x")
    y: Value = _spec("waypoints", "y")
    z: Value = _spec("waypoints", "z")
    psi: Value = _spec("waypoints", "psi")
    speed: Value = _spec("waypoints", "speed")
    accel: Value = _spec("waypoints", "accel")
    yaw_rate: Value = _spec("waypoints", "yaw_rate")
    min_leg: Value = _spec("waypoints", "min_leg")


_FAMILIES = {
    "helix": HelixFamily,
    "hover": HoverFamily,
    "circle": CircleFamily,
    "lemniscate": LemniscateFamily,
    "waypoints": WaypointsFamily,
}
#: the kinds with a family (``family = true``)
FAMILY_KINDS = tuple(_FAMILIES)

_MODELS = {
    "helix": HelixSection,
    "hover": HoverSection,
    "steps": StepsSection,
    "circle": CircleSection,
    "lemniscate": LemniscateSection,
    "waypoints": WaypointsSection,
    "file": FileSection,
}
#: the reference kinds of the ``[reference]`` table
KINDS = tuple(_MODELS)


def _kind(v):
    return v.get("kind", "helix") if isinstance(v, dict) else getattr(v, "kind", "helix")


def _is_family(v):
    return v.get("family", False) if isinstance(v, dict) else getattr(v, "family", False)


def check_kind(v):
    """``v`` unchanged if its ``kind`` is known and, with ``family = true``, has a family
    (a before-validator of the schema's ``reference`` field), else the error naming the
    field and the kinds."""
    kind = _kind(v)
    if not isinstance(kind, str) or kind not in _MODELS:
        raise _error("kind", f"must be one of {', '.join(KINDS)}; got {kind!r}")
    fam = _is_family(v)
    if not isinstance(fam, bool):
        raise _error("family", f"must be true or false; got {fam!r}")
    if fam and kind not in _FAMILIES:
        raise _error("family", f"no family of kind {kind!r} (families: {', '.join(FAMILY_KINDS)})")
    if not fam and isinstance(v, dict) and kind in _FAMILIES:
        for key, val in v.items():
            if key in SPECS[kind] and isinstance(val, list):
                raise _error(key, "a [low, high] range needs family = true (a mission per seed)")
    return v


def _tag(v) -> str | None:
    """The model of a ``[reference]`` table, tagged by class name (which the schema's error
    messages leave out of the field path)."""
    kind, fam = _kind(v), _is_family(v)
    models = _FAMILIES if fam is True else _MODELS
    model = models.get(kind) if isinstance(kind, str) else None
    return None if model is None else model.__name__


ReferenceSection = Annotated[
    Annotated[HelixSection, Tag("HelixSection")]
    | Annotated[HoverSection, Tag("HoverSection")]
    | Annotated[StepsSection, Tag("StepsSection")]
    | Annotated[CircleSection, Tag("CircleSection")]
    | Annotated[LemniscateSection, Tag("LemniscateSection")]
    | Annotated[WaypointsSection, Tag("WaypointsSection")]
    | Annotated[FileSection, Tag("FileSection")]
    | Annotated[HelixFamily, Tag("HelixFamily")]
    | Annotated[HoverFamily, Tag("HoverFamily")]
    | Annotated[CircleFamily, Tag("CircleFamily")]
    | Annotated[LemniscateFamily, Tag("LemniscateFamily")]
    | Annotated[WaypointsFamily, Tag("WaypointsFamily")],
    Discriminator(_tag),
]


def is_family(section) -> bool:
    """Whether a validated ``[reference]`` section is a family of missions."""
    return isinstance(section, _Family)


def numeric_keys(section) -> tuple[str, ...]:
    """The keys of a validated section that hold a number (in a family, a number or a
    range): what a sweep may vary; ``center`` as ``center.x`` and ``center.y``."""
    fam, out = is_family(section), []
    for name, v in section.model_dump().items():
        if name in ("kind", "family", "x0", "n_points") or isinstance(v, bool):
            continue
        if name == "center":
            out += ["center.x", "center.y"]
        elif isinstance(v, int | float) or (fam and isinstance(v, list)):
            out.append(name)
    return tuple(out)


def check_step(section, dt: float) -> None:
    """Every segment of the reference at least one step ``dt`` long (a step then crosses at
    most one knot, where :func:`~jaxquad.plant.references.reference_increment` is exact):
    else the error naming the field."""
    need = f"sim.dt = {dt:g} s (a rollout step may cross at most one knot)"
    if is_family(section):
        try:
            n = getattr(section, "n_points", 0)
            refs.family.check_ranges(section.kind, section.ranges(), n, dt)
        except refs.family.FamilyError as err:
            raise _error(_field_name(err.field), err.msg) from None
        return
    if section.kind == "steps" and section.blend < 2 * dt:
        raise _error("blend", f"must be >= 2 {need}")
    if section.kind == "waypoints":
        if section.times is not None:
            legs, field = np.diff(section.times), "times"
        else:
            legs = refs.fit.segment_times(section.points, section.speed, section.yaw_rate)
            field = "speed"
        if legs.min() < dt:
            k = int(np.argmin(legs))
            raise _error(field, f"leg {k} lasts {legs[k]:g} s, less than {need}")
    if section.kind == "file":
        h = np.diff(refs.read_samples(section.path)[0])
        if h.min() < dt:
            k = int(np.argmin(h))
            raise _error("path", f"samples {k} and {k + 1} are {h[k]:g} s apart, less than {need}")


def build(section, dtype):
    """The reference pytree of a validated section, leaves of ``dtype`` (a family:
    :class:`~jaxquad.plant.references.ReferenceFamily`, drawn per seed)."""
    s, a = section, lambda v: jnp.asarray(v, dtype)  # noqa: E731
    if is_family(s):
        return refs.reference_family(
            s.kind, n_points=getattr(s, "n_points", 4), clockwise=getattr(s, "clockwise", False),
            flying_start=s.x0 is None, dtype=dtype, **s.ranges(),
        )  # fmt: skip
    if s.kind == "helix":
        return refs.HelixReference(a(s.z0), a(s.climb), a(s.radius), a(s.omega), a(s.psi))
    if s.kind == "hover":
        return refs.hover(s.x, s.y, s.z, s.psi, dtype=dtype)
    if s.kind == "steps":
        return refs.steps(s.points, s.times, s.blend, dtype=dtype)
    if s.kind == "circle":
        keys = ("radius", "period", "z0", "climb", "psi", "yaw_rate", "phase", "clockwise")
        return refs.circle(tuple(s.center), **{k: getattr(s, k) for k in keys}, dtype=dtype)
    if s.kind == "lemniscate":
        keys = ("a", "b", "period", "z0", "climb", "psi", "yaw_rate")
        return refs.lemniscate(tuple(s.center), **{k: getattr(s, k) for k in keys}, dtype=dtype)
    if s.kind == "waypoints":
        return refs.waypoints(s.points, s.times, s.speed, s.yaw_rate, s.order, dtype=dtype)
    return refs.sampled(*refs.read_samples(s.path), dtype=dtype)


def initial_state(section, ref) -> list[float]:
    """X(0) (12 entries): ``x0`` with zero rates if given, else
    :func:`~jaxquad.plant.references.start_state` (X_d(0) + :data:`START_OFFSET`, the
    reference's rates). A family without ``x0``: zeros (each run starts at its drawn
    mission's start, :func:`jaxquad.plant.family.draw_reference`)."""
    if section.x0 is not None:
        return list(section.x0) + [0.0] * 6
    if is_family(section):
        return [0.0] * 12
    return [float(v) for v in np.asarray(refs.start_state(ref), np.float64)]
