"""The configuration vocabulary the job configs share (``jaxquad sweep`` and ``report``;
``jaxquad tune`` uses the strict base): the strict base model (unknown keys are errors),
``seeds``, the rollout section ``[sim]``, the base (plant, design, gains) merged from
``base_config``, ``gains`` and ``[base]``, and the error that names a field."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from jaxquad.config.schema import Config, ConfigError, parse_config, read_toml

__all__ = ["Strict", "Seeds", "Sim", "FieldError", "merge", "base_data", "base_config"]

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
    dtype; the base's ``[sim]`` is dropped (the job's own ``[sim]`` decides the rollout)."""
    base = base_data(cfg, root)
    base.pop("sim", None)
    try:
        base_cfg = parse_config(base)
    except ConfigError as err:
        raise ConfigError(f"base: {err}") from None
    base_cfg.sim.dtype = cfg.sim.dtype
    return base_cfg
