"""The configuration vocabulary the job configs share (``jaxquad sweep`` and ``report``;
``jaxquad tune`` uses the strict base): the strict base model (unknown keys are errors),
``seeds``, the rollout section ``[sim]``, the base (plant, design, gains) merged from
``base_config``, ``gains`` and ``[base]``, and the error that names a field."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from jaxquad.config.schema import Config, ConfigError, parse_config, read_toml
from jaxquad.plant.family import DisturbanceFamily
from jaxquad.sim.closed_loop import SimConfig

__all__ = [
    "Strict", "Seeds", "Sim", "JobSections", "FieldError", "merge", "base_data", "base_config",
    "with_reference", "absolute_path",
]  # fmt: skip

NonNeg = Annotated[int, Field(ge=0)]
PosInt = Annotated[int, Field(gt=0)]
Pos = Annotated[float, Field(gt=0)]


class Strict(BaseModel):
    """Every job config's base: unknown keys are errors."""

    model_config = ConfigDict(extra="forbid")


class Seeds(Strict):
    start: NonNeg = 0
    count: PosInt = 16


class Sim(Strict):
    duration: Pos = 20.0
    dt: Annotated[float, Field(gt=0, lt=0.05)] = 1e-3
    windows: list[Annotated[list[float], Field(min_length=2, max_length=2)]] | None = None
    dtype: Literal["float32", "float64"] = "float32"
    max_position_error: Pos = 20.0


class JobSections:
    """What the sweep and report configs (pydantic models with ``controllers``, ``seeds``:
    a count or :class:`Seeds`, ``sim``: :class:`Sim` and ``family``: overrides of
    :class:`~jaxquad.plant.family.DisturbanceFamily`) share: the checks, the rollout, the
    family, the seed list."""

    def check_sections(self) -> None:
        """Repeated controllers, seeds at or above 2**31, a horizon under one step, bad
        windows: :class:`FieldError` naming the field. A seed count becomes
        ``Seeds(start=0, count=n)``."""
        if len(set(self.controllers)) != len(self.controllers):
            raise FieldError("controllers", "repeated controller")
        if isinstance(self.seeds, int):
            self.seeds = Seeds(start=0, count=self.seeds)
        if self.seeds.start + self.seeds.count > 2**31:
            raise FieldError("seeds", "seeds must stay below 2**31")
        if self.sim.duration < self.sim.dt:
            raise FieldError("sim.duration", f"must be at least one step (dt = {self.sim.dt:g} s)")
        try:
            self.sim_config()
        except ValueError as err:
            raise FieldError("sim.windows", str(err)) from None

    def rollout(self, **extra) -> SimConfig:
        """The ``[sim]`` section as a :class:`~jaxquad.sim.SimConfig` (``extra``: more of
        its fields)."""
        s = self.sim
        w = None if s.windows is None else tuple(map(tuple, s.windows))
        return SimConfig(
            dt=s.dt, duration=s.duration, windows=w, max_position_error=s.max_position_error,
            **extra,
        )  # fmt: skip

    def sim_config(self) -> SimConfig:
        return self.rollout()

    def disturbance_family(self) -> DisturbanceFamily:
        return DisturbanceFamily.from_mapping(self.family)

    @property
    def seed_list(self) -> list[int]:
        return list(range(self.seeds.start, self.seeds.start + self.seeds.count))


class FieldError(ValueError):
    """Raised in a validator: becomes ``config field '<field>': <msg>``."""

    def __init__(self, field, msg):
        super().__init__(f"config field '{field}': {msg}")


def merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def base_data(cfg, root: Path | None = None) -> dict:
    """The merged base mapping of a sweep or report config: ``base_config``, then
    ``gains``, then ``[base]``."""
    data: dict = {}
    for key in ("base_config", "gains"):
        path = getattr(cfg, key)
        if path is not None:
            p = Path(path) if root is None or Path(path).is_absolute() else root / path
            data = merge(data, read_toml(p, f"config field '{key}': file"))
    return merge(data, cfg.base)


def base_config(cfg, root: Path | None = None) -> Config:
    """The validated base (:func:`base_data`) of a sweep or report config ``cfg``, with its
    dtype; the base's ``[sim]`` is dropped (the job's own ``[sim]`` decides the rollout).
    A relative ``reference.path`` is read from ``root``, as the base files are."""
    base = base_data(cfg, root)
    base.pop("sim", None)
    try:
        base_cfg = parse_config(base, root)
    except ConfigError as err:
        raise ConfigError(f"base: {err}") from None
    base_cfg.sim.dtype = cfg.sim.dtype
    return base_cfg


def absolute_path(section: dict | None, root: Path | None) -> None:
    """A ``kind = "file"`` mission's relative ``path``, made relative to ``root`` (the folder
    of the job file that names it), in place."""
    if root is not None and isinstance(section, dict) and isinstance(section.get("path"), str):
        if not Path(section["path"]).is_absolute():
            section["path"] = str(Path(root) / section["path"])


def with_reference(data: dict, reference: dict | None, field: str, root: Path | None = None):
    """The simulate :class:`~jaxquad.config.Config` of the mapping ``data`` with its
    ``[reference]`` replaced by ``reference`` (``None``: kept; X(0) the mission's own unless
    it gives ``x0``); an error names the field as ``<field>.<key>`` instead of
    ``reference.<key>``."""
    data = dict(data) if reference is None else {**data, "reference": reference}
    try:
        return parse_config(data, root)
    except ConfigError as err:
        msg = str(err).replace("config field 'reference", f"config field '{field}", 1)
        raise ConfigError(msg) from None
