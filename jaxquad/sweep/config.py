"""TOML schema of ``jaxquad sweep`` (pydantic, ``extra="forbid"``: unknown keys are errors).

:func:`load_sweep_config` raises :class:`jaxquad.ConfigError` with one line naming the field
(``config field 'parameters[0].grid.num': ...``); the CLI turns it into exit status 2 before
anything is written. The reference is ``docs/sweeps.md``; ``sweeps/sweep_*.toml`` are
examples. The base (plant, design, gains) is ``base_config`` (a simulate TOML), then
``gains`` (a tuner ``gains.toml``), then the inline ``[base]`` table, merged in that order;
the resolved config (:func:`resolved_toml`) carries the merged base inline, so it reruns on
its own.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, ValidationError, model_validator

from jaxquad.config.schema import Config, ConfigError, format_error, read_toml
from jaxquad.config.sections import FieldError as _Field
from jaxquad.config.sections import (
    JobSections,
    Seeds,
    Sim,
    Strict,
    absolute_path,
    base_config,
    base_data,
)
from jaxquad.control import registry

__all__ = [
    "SweepConfig",
    "Parameter",
    "load_sweep_config",
    "parse_sweep_config",
    "base_data",
    "base_config",
]

NonNeg = Annotated[int, Field(ge=0)]
PosInt = Annotated[int, Field(gt=0)]
Pos = Annotated[float, Field(gt=0)]


class Grid(Strict):
    start: float
    stop: float
    num: PosInt
    log: bool = False


class Sample(Strict):
    method: Literal["random", "lhs", "sobol"] = "random"
    n: PosInt = 64
    seed: NonNeg = 0


class Plot(Strict):
    metric: str = "rmse_x"  # a metric column without its window, e.g. rmse_z, chattering_u2
    window: int = -1  # index into the windows (-1: the last)
    stat: Literal["mean", "median", "p95", "max"] = "mean"


class Parameter(Strict):
    """One swept quantity: ``name`` a dotted path (``gains.lam.x``, ``family.gust_amp``),
    ``mode`` set (the value) or scale (times the base); values from exactly one of
    ``values``, ``grid`` or (with a top-level ``[sample]``) ``low``/``high``/``log``;
    ``name = "reference"`` takes ``tables``, whole ``[reference]`` tables (the point's value
    is the table's index)."""

    name: str
    mode: Literal["set", "scale"] = "set"
    values: list[float] | None = None
    tables: list[dict] | None = None  # name = "reference": one point per [reference] table
    grid: Grid | None = None
    low: float | None = None
    high: float | None = None
    log: bool = False


class SweepConfig(JobSections, Strict):
    controllers: Annotated[list[Literal[registry.CONTROLLERS]], Field(min_length=1)] = ["ptcm"]
    base_config: str | None = None  # a simulate config (plant, design, gains)
    gains: str | None = None  # a tuner gains.toml ([ptcm] / [cmtc] fragment)
    base: dict = {}  # inline simulate config, merged last (the resolved config uses it)
    seeds: Annotated[int, Field(gt=0)] | Seeds = 16
    chunk: PosInt | None = None  # points per chunk; default ~2048 runs per chunk
    sim: Sim = Sim()
    family: dict[str, float | int | bool | list[float]] = {}  # DisturbanceFamily overrides
    sample: Sample | None = None
    parameters: list[Parameter] = []
    plot: Plot = Plot()

    @model_validator(mode="after")
    def _check(self):
        self.check_sections()
        if not -len(self.sim_config().windows) <= self.plot.window < len(self.sim_config().windows):
            raise _Field("plot.window", "not an index into the windows")
        try:
            self.disturbance_family()
        except (TypeError, ValueError) as err:
            raise _Field("family", str(err).splitlines()[0]) from None
        names = [p.name for p in self.parameters]
        for i, p in enumerate(self.parameters):
            _check_parameter(f"parameters[{i}]", p, self.sample is not None)
            if names.index(p.name) != i:
                raise _Field(f"parameters[{i}].name", f"{p.name!r} is swept twice")
        if self.sample is not None and not self.parameters:
            raise _Field("sample", "needs at least one parameter to sample")
        return self


def _check_parameter(where: str, p: Parameter, sampled: bool) -> None:
    if p.name == "reference" or p.tables is not None:
        if p.name != "reference":
            raise _Field(f"{where}.tables", "only for name = 'reference' (whole tables)")
        if sampled or p.values is not None or p.grid is not None or p.low is not None:
            raise _Field(f"{where}.tables", "name = 'reference' takes tables only (no [sample])")
        if not p.tables:
            raise _Field(f"{where}.tables", "give a non-empty list of [reference] tables")
        if p.mode != "set":
            raise _Field(f"{where}.mode", "tables are set, not scaled")
        return
    given = [k for k in ("values", "grid") if getattr(p, k) is not None]
    has_box = p.low is not None or p.high is not None
    if sampled:
        if given:
            raise _Field(f"{where}.{given[0]}", "not allowed with [sample]: give low and high")
        if p.low is None or p.high is None:
            raise _Field(f"{where}.low", "[sample] needs low and high")
        if not p.low < p.high:
            raise _Field(f"{where}.low", f"empty range: need low < high, got {p.low}, {p.high}")
        if p.log and p.low <= 0:
            raise _Field(f"{where}.low", "log = true needs low > 0")
        return
    if has_box:
        raise _Field(f"{where}.low", "low/high need a top-level [sample] table")
    if len(given) != 1:
        raise _Field(f"{where}", "give exactly one of values or grid (or low/high with [sample])")
    if p.values is not None and not p.values:
        raise _Field(f"{where}.values", "empty list")
    if p.grid is not None:
        g = p.grid
        if g.num > 1 and g.start == g.stop:
            raise _Field(f"{where}.grid", "empty range: start == stop with num > 1")
        if g.log and (g.start <= 0 or g.stop <= 0):
            raise _Field(f"{where}.grid", "log = true needs start > 0 and stop > 0")


def parse_sweep_config(data: dict, root: Path | None = None) -> tuple[SweepConfig, Config]:
    """Validate a sweep mapping; returns it and its base :class:`jaxquad.Config`. Raises
    :class:`jaxquad.ConfigError` (one line naming the field). Parameter names are checked
    by :func:`jaxquad.sweep.space.points`. A ``kind = "file"`` mission in a parameter's
    ``tables`` is read relative to ``root`` (the sweep file's folder), as in ``[base]``."""
    params = data.get("parameters") if isinstance(data, dict) else None
    if root is not None and isinstance(params, list):
        params = copy.deepcopy(params)
        for p in params:
            tables = p.get("tables") if isinstance(p, dict) else None
            for table in tables if isinstance(tables, list) else ():
                absolute_path(table, root)
        data = {**data, "parameters": params}
    try:
        cfg = SweepConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_error(err)) from None
    return cfg, base_config(cfg, root)


def load_sweep_config(path: str | Path) -> tuple[SweepConfig, Config]:
    """Read and validate a sweep TOML (relative base paths are read next to it)."""
    return parse_sweep_config(read_toml(Path(path), "config file"), Path(path).parent)
