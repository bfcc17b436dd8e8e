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
    "ReferenceSection", "KINDS", "START_OFFSET", "build", "check_kind", "check_step",
    "initial_state",
]  # fmt: skip

Finite = Annotated[float, Field(allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Vec6 = Annotated[list[Finite], Field(min_length=6, max_length=6)]
Point = Annotated[list[Finite], Field(min_length=4, max_length=4)]  # [x, y, z, psi]
Points = Annotated[list[Point], Field(min_length=2)]
XY = Annotated[list[Finite], Field(min_length=2, max_length=2)]

START_OFFSET = refs.START_OFFSET


def _error(field: str, msg: str) -> ValueError:
    return ValueError(f"config field 'reference.{field}': {msg}")


def _increasing(name: str, times: list[float]) -> None:
    for k in range(len(times) - 1):
        if not times[k + 1] > times[k]:
            raise _error(name, f"must be strictly increasing (entries {k} and {k + 1})")


class _Kind(BaseModel):
    model_config = ConfigDict(extra="forbid")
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


def check_kind(v):
    """``v`` unchanged if its ``kind`` is known (a before-validator of the schema's
    ``reference`` field), else the error naming the field and the kinds."""
    kind = _kind(v)
    if not isinstance(kind, str) or kind not in _MODELS:
        raise _error("kind", f"must be one of {', '.join(KINDS)}; got {kind!r}")
    return v


def _tag(v) -> str | None:
    """The model of a ``[reference]`` table, tagged by class name (which the schema's error
    messages leave out of the field path)."""
    model = _MODELS.get(_kind(v)) if isinstance(_kind(v), str) else None
    return None if model is None else model.__name__


ReferenceSection = Annotated[
    Annotated[HelixSection, Tag("HelixSection")]
    | Annotated[HoverSection, Tag("HoverSection")]
    | Annotated[StepsSection, Tag("StepsSection")]
    | Annotated[CircleSection, Tag("CircleSection")]
    | Annotated[LemniscateSection, Tag("LemniscateSection")]
    | Annotated[WaypointsSection, Tag("WaypointsSection")]
    | Annotated[FileSection, Tag("FileSection")],
    Discriminator(_tag),
]


def check_step(section, dt: float) -> None:
    """Every segment of the reference at least one step ``dt`` long (a step then crosses at
    most one knot, where :func:`~jaxquad.plant.references.reference_increment` is exact):
    else the error naming the field."""
    need = f"sim.dt = {dt:g} s (a rollout step may cross at most one knot)"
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
    """The reference pytree of a validated section, leaves of ``dtype``."""
    s, a = section, lambda v: jnp.asarray(v, dtype)  # noqa: E731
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
    reference's rates)."""
    if section.x0 is not None:
        return list(section.x0) + [0.0] * 6
    return [float(v) for v in np.asarray(refs.start_state(ref), np.float64)]
