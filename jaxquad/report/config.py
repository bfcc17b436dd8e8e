"""Settings of ``jaxquad report`` (pydantic, ``extra="forbid"``: unknown keys are errors).

A report TOML names the controllers, the seeds, the rollout (``[sim]``, as the sweep's),
the disturbance family (``[family]``, :class:`~jaxquad.plant.family.DisturbanceFamily`
overrides), the base (``base_config``: a simulate TOML, ``gains``: a tuner ``gains.toml``,
``[base]``: inline, merged in that order, as a sweep's), the gain sets compared side by
side (``[[sets]]``: one controller, each set a label and a ``gains.toml`` or inline gains
over the base; none: the controllers themselves are compared) and the presentation
(``[report]``). ``--config`` also takes a plain simulate TOML: it becomes the base, and its
``[sim]`` ``dt``, ``duration``, ``dtype``, ``max_position_error`` the rollout's. Flags
(``--controller``, ``--seeds``, ``--duration``, ``--dtype``, ``--gains``) override the file:
one bare ``--gains FILE`` is merged into the base (as before gain sets existed); several,
or one ``LABEL=FILE`` or ``table2`` (the base gains), are the gain sets
(:mod:`jaxquad.report.sets`).

Every problem is a :class:`jaxquad.ConfigError` of one line naming the field or flag and its
allowed range; :func:`resolved_text` is the config with every default filled in and the
base inline, the file ``DIR/config.toml`` that ``--resume`` checks and that reruns the
report on its own.
"""

from __future__ import annotations

import re
from pathlib import Path
from types import SimpleNamespace
from typing import Annotated, Literal

from pydantic import Field, ValidationError

from jaxquad.config import parse_config, read_toml
from jaxquad.config.schema import Config, ConfigError, format_error
from jaxquad.config.sections import (
    FieldError,
    JobSections,
    Seeds,
    absolute_path,
    base_config,
    merge,
    with_reference,
)
from jaxquad.config.sections import Sim as _SweepSim
from jaxquad.config.sections import Strict as _M
from jaxquad.control import registry
from jaxquad.jobs.record import to_toml
from jaxquad.plant.family import check_family
from jaxquad.report.sets import (
    _LABEL_RULE,
    LABEL,
    GainSet,
    base_dump,
    check_gains_file,
    gain_sets_from_flags,
    is_comparison,
    resolve_sets,
)
from jaxquad.sim.closed_loop import SimConfig

__all__ = [
    "ReportConfig", "load_report_config", "mission_base", "resolved_text", "SIMULATE_SECTIONS",
]  # fmt: skip

#: the top-level tables of a simulate TOML (``docs/configuration.md``)
SIMULATE_SECTIONS = {"sim", "plant", "disturbance", "reference", "ptcm", "cmtc", "design"}
_SIM_KEYS = ("dt", "duration", "dtype", "max_position_error")
PosInt = Annotated[int, Field(gt=0)]


class Sim(_SweepSim):
    duration: Annotated[float, Field(gt=0)] = 80.0


class Presentation(_M):
    """``[report]``: trajectory sampling, worst seeds, bootstrap."""

    envelope_hz: Annotated[float, Field(gt=0, le=100)] = 10.0  # error traces of every seed
    worst: Annotated[int, Field(ge=0, le=10)] = 3  # worst seeds re-simulated per controller
    worst_hz: Annotated[float, Field(gt=0, le=1000)] = 100.0
    bootstrap: Annotated[int, Field(ge=100, le=100_000)] = 1000  # resamples
    ci: Annotated[float, Field(gt=0, lt=1)] = 0.95
    rng_seed: Annotated[int, Field(ge=0)] = 0


class ReportConfig(JobSections, _M):
    controllers: Annotated[list[Literal[registry.CONTROLLERS]], Field(min_length=1)] = list(
        registry.CONTROLLERS
    )
    base_config: str | None = None
    gains: str | None = None
    base: dict = {}
    seeds: PosInt | Seeds = 4096
    # seeds per chunk (one chunk file, the unit of --resume, and the lanes of one rollout):
    # 512 measured best for 80-s reports on this 2-core CPU (docs/reports.md, "Measured")
    chunk: PosInt = 512
    sim: Sim = Sim()
    family: dict[str, float | int | bool | list[float]] = {}
    report: Presentation = Presentation()
    # gain sets of one controller, compared on the same seeds (first: the baseline)
    sets: list[GainSet] = []
    # more missions the compared sets (or controllers) fly, on the same seeds: label -> a
    # [reference] table as in a simulate config; the page gets a section per mission
    missions: dict[str, dict] | None = None

    def sim_config(self) -> SimConfig:
        """The Monte Carlo rollout: default windows [0, T] and [10, T] (T > 10), the error
        traces decimated to ``report.envelope_hz``."""
        return self.rollout(decimate=self.decimation(self.report.envelope_hz))

    def decimation(self, hz: float) -> int:
        return max(1, round(1.0 / (hz * self.sim.dt)))


def _fail(field: str, msg: str):
    raise ConfigError(f"config field '{field}': {msg}")


def _validate(data: dict, root: Path | None) -> tuple[ReportConfig, Config]:
    try:
        cfg = ReportConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_error(err)) from None
    try:
        cfg.check_sections()
    except FieldError as err:
        raise ConfigError(str(err)) from None
    sim = cfg.sim_config()
    n = round(sim.duration / sim.dt)
    for key in ("envelope_hz", "worst_hz"):
        k = cfg.decimation(getattr(cfg.report, key))
        if n % k:
            _fail(f"report.{key}", f"1/({key} dt) = {k} steps must divide the {n} steps")
    base_cfg = base_config(cfg, root)
    try:
        check_family(cfg.disturbance_family(), _nominal(base_cfg))
    except (TypeError, ValueError) as err:
        _fail("family", str(err).splitlines()[0])
    resolve_sets(cfg, base_cfg, root)
    for label, section in (cfg.missions or {}).items():
        if not re.fullmatch(LABEL, label):
            _fail(f"missions.{label}", f"a mission label is {_LABEL_RULE}")
        absolute_path(section, root)
        mission_base(cfg, base_cfg, label)
    return cfg, base_cfg


def mission_base(cfg: ReportConfig, base_cfg: Config, label: str) -> Config:
    """The base flying mission ``label`` (:func:`jaxquad.config.sections.with_reference`),
    the report's dtype; a problem names ``missions.<label>.<key>``."""
    data = {**base_dump(base_cfg), "sim": {"dt": cfg.sim.dt}}
    out = with_reference(data, cfg.missions[label], f"missions.{label}")
    out.sim.dtype = cfg.sim.dtype
    return out


def _nominal(base_cfg: Config):
    """A stand-in with the base's nominal plant (what :func:`check_family` reads)."""
    return SimpleNamespace(plant=SimpleNamespace(**base_cfg.plant.model_dump()))


def _is_simulate(data: dict) -> bool:
    """A simulate TOML: only simulate tables, and one besides ``[sim]`` (a file with only a
    ``[sim]`` table is read as a report TOML)."""
    return bool(set(data) - {"sim"}) and set(data) <= SIMULATE_SECTIONS


def load_report_config(
    path: str | Path | None = None,
    overrides: dict | None = None,
    gains: str | list[str] | None = None,
) -> tuple[ReportConfig, Config]:
    """Read ``path`` (a report or simulate TOML, or none: defaults), apply the flag
    ``overrides`` (``{"controllers": [...], "seeds": 16, "sim.duration": 2.0, ...}``, None
    values skipped) and the ``--gains`` flags (one bare path: merged into the base; several,
    or ``LABEL=PATH`` / ``table2``: the gain sets, replacing the file's ``[[sets]]``);
    returns the config and its base."""
    data = read_toml(path, "--config file") if path is not None else {}
    root = Path(path).parent if path is not None else None
    if _is_simulate(data):
        parse_config(data)  # the simulate schema names a bad field (sim.trajectory_hz unused)
        sim = {k: v for k, v in data.get("sim", {}).items() if k in _SIM_KEYS}
        data = {"base": {k: v for k, v in data.items() if k != "sim"}, "sim": sim}
    for dotted, value in (overrides or {}).items():
        if value is not None:
            node = data
            *parents, leaf = dotted.split(".")
            for p in parents:
                node = node.setdefault(p, {})
                if not isinstance(node, dict):
                    _fail(p, "must be a table")
            node[leaf] = value
    specs = [gains] if isinstance(gains, str) else list(gains or [])
    if is_comparison(specs):
        ctrls = data.get("controllers", ReportConfig.model_fields["controllers"].default)
        if not isinstance(ctrls, list) or len(ctrls) != 1 or ctrls[0] not in registry.CONTROLLERS:
            raise ConfigError(
                "--gains: comparing gain sets needs one controller: add --controller ptcm "
                "or --controller cmtc (--controller both compares the controllers)"
            )
        data["sets"] = gain_sets_from_flags(specs, ctrls[0])
    elif specs:
        frag = read_toml(specs[0], "--gains file")
        check_gains_file(frag, f"--gains '{specs[0]}'")
        if not set(frag) & set(registry.CONTROLLERS):
            raise ConfigError(f"--gains '{specs[0]}': a tuner gains.toml has a [ptcm] or "
                              "[cmtc] table, got none")  # fmt: skip
        try:
            parse_config(frag)
        except ConfigError as err:
            raise ConfigError(f"--gains '{specs[0]}': {err}") from None
        data["base"] = merge(data.get("base", {}), frag)
    return _validate(data, root)


def resolved(cfg: ReportConfig, base_cfg: Config) -> dict:
    """Every default filled in, seeds as ``{start, count}``, the windows, the base inline."""
    d = cfg.model_dump(exclude={"base_config", "gains", "base"}, exclude_none=True)
    d["sim"].pop("windows", None)  # last, as in the first run's text: a rerun of the
    d["sim"]["windows"] = [list(w) for w in cfg.sim_config().windows]  # file gives it again
    if not d["sets"]:
        del d["sets"]  # the resolved text (and fingerprint) of a report without sets as before
    return {**d, "base": base_dump(base_cfg)}


def resolved_text(cfg: ReportConfig, base_cfg: Config) -> str:
    """:func:`resolved` as TOML (``jaxquad report --config DIR/config.toml`` reruns it)."""
    return "# jaxquad report: resolved configuration\n" + to_toml(resolved(cfg, base_cfg))
