"""TOML configuration -> validated settings -> pytrees (scenario, gains, design).

Validation uses pydantic (``extra="forbid"``: unknown keys are errors) so that every bad
value is reported with its dotted field name and allowed range. :func:`load_config` raises
:class:`ConfigError` with a one-line message; the CLI turns it into exit status 2.
Every section is optional; omitted fields take the paper's values (README, "Configuration").

Precision is an explicit step: loading a configuration switches no ``jax.config`` flag.
A ``float64`` configuration needs ``jax_enable_x64`` on before any array is built; entry
points call :func:`enable_x64_if_needed` (the CLI does), library users may do the same or
call ``jax.config.update("jax_enable_x64", True)`` themselves.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Literal

import jax
import jax.numpy as jnp
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from jaxquad.config import build
from jaxquad.config.reference import HelixSection, ReferenceSection, check_kind, check_step
from jaxquad.control.params import (
    DESIGN_DEFAULTS,
    TABLE2_CMTC,
    TABLE2_PTCM,
    CMTCGains,
    FuzzyDesign,
    PTCMGains,
)
from jaxquad.fuzzy import METHODS
from jaxquad.plant.scenario import Scenario

__all__ = [
    "Config", "ConfigError", "design_changes", "enable_x64_if_needed", "format_error",
    "load_config", "parse_config",
]  # fmt: skip

Vec6 = Annotated[list[float], Field(min_length=6, max_length=6)]
Pos = Annotated[float, Field(gt=0)]


class ConfigError(ValueError):
    """A configuration problem; ``str(err)`` is a one-line message naming the field."""


class _M(BaseModel):
    model_config = ConfigDict(extra="forbid")


class SimSection(_M):
    dt: Annotated[float, Field(gt=0, lt=0.05)] = 1e-3
    duration: Pos = 80.0
    dtype: Literal["float32", "float64"] = "float64"
    trajectory_hz: Annotated[float, Field(gt=0, le=1000)] = 100.0
    max_position_error: Pos = 20.0


class PlantSection(_M):
    m: Pos = 2.8
    Ix: Pos = 1.98e-2
    Iy: Pos = 1.92e-2
    Iz: Pos = 2.94e-2
    kx: Annotated[float, Field(ge=0)] = 0.24
    ky: Annotated[float, Field(ge=0)] = 0.24
    kz: Annotated[float, Field(ge=0)] = 0.24
    g: Pos = 9.8


class DisturbanceSection(_M):
    sin_amp: list[float] = [0.4, 0.25, 0.15]
    sin_freq: list[float] = [0.5, 1.3, 3.1]
    sin_phase: list[float] = [0.0, 1.0, 2.0]
    gust_t0: list[float] = [8.0, 27.0, 46.0, 63.0]
    gust_dur: list[Pos] = [3.0, 2.0, 4.0, 2.5]
    gust_amp: list[float] = [0.6, -0.5, 0.6, -0.4]
    d14_amp: Annotated[list[float], Field(min_length=2, max_length=2)] = [1.5, 1.5]
    d14_freq: Annotated[list[float], Field(min_length=2, max_length=2)] = [0.5, 0.5]
    d14_phase: Annotated[list[float], Field(min_length=2, max_length=2)] = [0.0, 0.0]
    damping: Annotated[list[float], Field(min_length=3, max_length=3)] = [0.15, 0.15, 0.15]
    dm_amp: Annotated[float, Field(ge=0)] = 1.2
    dI_amp: Annotated[list[float], Field(min_length=3, max_length=3)] = [0.7e-2, 0.7e-2, 1e-2]
    variation_freq: Annotated[float, Field(ge=0)] = 1.0


def _positive(name):
    def check(v):
        if any(x <= 0 for x in v):
            raise ValueError(f"every entry of {name} must be > 0")
        return v

    return check


class PTCMSection(_M):
    lam: Vec6 = list(TABLE2_PTCM["lam"])
    gamma_f: Vec6 = list(TABLE2_PTCM["gamma_f"])
    gamma_g: Vec6 = list(TABLE2_PTCM["gamma_g"])
    gamma_eta: Vec6 = list(TABLE2_PTCM["gamma_eta"])
    gamma_alpha: Vec6 = list(TABLE2_PTCM["gamma_alpha"])
    gamma_mu: Vec6 = list(TABLE2_PTCM["gamma_mu"])
    N: Vec6 = list(TABLE2_PTCM["N"])
    vartheta: Vec6 | None = None  # default N / 10
    type_reduction: Literal[METHODS] = "exact"
    g_floor: Annotated[float, Field(ge=0)] = 0.0

    @field_validator("N")
    @classmethod
    def _n_range(cls, v):
        if any(not (0 < x <= 1) for x in v):
            raise ValueError("every entry of N must be in (0, 1]")
        return v

    _pos = field_validator("lam", "gamma_f", "gamma_g", "gamma_eta", "gamma_alpha", "gamma_mu")(
        classmethod(lambda cls, v: _positive("the gains")(v))
    )

    @field_validator("vartheta")
    @classmethod
    def _vartheta(cls, v):
        return v if v is None else _positive("vartheta")(v)


class CMTCSection(_M):
    lam: Vec6 = list(TABLE2_CMTC["lam"])
    gamma_f: Vec6 = list(TABLE2_CMTC["gamma_f"])
    gamma_g: Vec6 = list(TABLE2_CMTC["gamma_g"])
    alpha: Vec6 = list(TABLE2_CMTC["alpha"])
    beta: Vec6 = list(TABLE2_CMTC["beta"])
    vartheta: Vec6 = list(TABLE2_CMTC["vartheta"])
    st_form: Literal["standard", "literal"] = "standard"
    gravity_prior: bool = False
    g_floor: Annotated[float, Field(ge=0)] = 0.0

    _pos = field_validator("lam", "gamma_f", "gamma_g", "alpha", "beta")(
        classmethod(lambda cls, v: _positive("the gains")(v))
    )
    _vartheta = field_validator("vartheta")(classmethod(lambda cls, v: _positive("vartheta")(v)))


class DesignSection(_M):
    edot_scale: Vec6 = list(DESIGN_DEFAULTS["edot_scale"])
    s_scale: Vec6 = list(DESIGN_DEFAULTS["s_scale"])
    att_scale: Annotated[list[Pos], Field(min_length=2, max_length=2)] = list(
        DESIGN_DEFAULTS["att_scale"]
    )
    sigma_lo: Annotated[float, Field(gt=0)] = DESIGN_DEFAULTS["sigma_lo"]
    sigma_hi: Annotated[float, Field(gt=0)] = DESIGN_DEFAULTS["sigma_hi"]
    filter_omega: Pos = DESIGN_DEFAULTS["filter_omega"]
    filter_zeta: Pos = DESIGN_DEFAULTS["filter_zeta"]

    _pos = field_validator("edot_scale", "s_scale")(
        classmethod(lambda cls, v: _positive("the scales")(v))
    )


def design_changes(config: Config) -> dict:
    """The ``[design]`` fields of ``config`` that differ from the defaults (what a tuner
    ``gains.toml`` records beside the gains, so they fly with the design they were tuned
    for)."""
    default = DesignSection().model_dump()
    return {k: v for k, v in config.design.model_dump().items() if v != default[k]}


class Config(_M):
    sim: SimSection = SimSection()
    plant: PlantSection = PlantSection()
    disturbance: DisturbanceSection = DisturbanceSection()
    reference: ReferenceSection = HelixSection()  # any kind (jaxquad.config.reference)
    ptcm: PTCMSection = PTCMSection()
    cmtc: CMTCSection = CMTCSection()
    design: DesignSection = DesignSection()

    _kind = field_validator("reference", mode="before")(classmethod(lambda cls, v: check_kind(v)))

    # --- pytrees -----------------------------------------------------------------------
    @property
    def dtype(self):
        """The configured float type. Raises :class:`ConfigError` for ``float64`` while
        ``jax_enable_x64`` is off (JAX would silently build float32 arrays); it switches no
        flag itself (:func:`enable_x64_if_needed`)."""
        if self.sim.dtype == "float32":
            return jnp.float32
        if not jax.config.jax_enable_x64:
            raise ConfigError(
                "sim.dtype = 'float64' needs jax_enable_x64: call "
                "jax.config.update('jax_enable_x64', True) before building arrays, or use "
                "float32 (jaxquad.config.enable_x64_if_needed(cfg) does the first)"
            )
        return jnp.float64

    def scenario(self) -> Scenario:
        """The configured scenario pytree (:func:`jaxquad.config.build.scenario`)."""
        return build.scenario(self)

    def design_tree(self, gravity_prior: bool = False) -> FuzzyDesign:
        """The configured fuzzy design (:func:`jaxquad.config.build.design`)."""
        return build.design(self, gravity_prior)

    def ptcm_gains(self) -> PTCMGains:
        """The configured PTCM gains (:func:`jaxquad.config.build.ptcm_gains`)."""
        return build.ptcm_gains(self)

    def cmtc_gains(self) -> CMTCGains:
        """The configured CMTC gains (:func:`jaxquad.config.build.cmtc_gains`)."""
        return build.cmtc_gains(self)


_TYPE_TAGS = ("float", "int", "str", "bool")


def _model_names() -> set[str]:
    """Names of the pydantic models (what pydantic puts in a union error's path)."""
    out, todo = set(), [BaseModel]
    while todo:
        for c in todo.pop().__subclasses__():
            out.add(c.__name__)
            todo.append(c)
    return out


def format_error(err: ValidationError) -> str:
    """The one-line message of every config schema: ``config field '<path>': <msg>``, the
    path spelled ``section.key[index].key``. Of a union's errors (``int | {start, count}``,
    ``float | list``) the one of the member the input was meant for is kept (not a "wrong
    type" error, if there is one) and the members' names are left out of the path; a
    validator's own message (already ``config field '...'``) is kept as it is."""
    errs = err.errors()
    e = next((x for x in errs if not x["type"].endswith(("_type", "_parsing"))), errs[0])
    msg = e["msg"].removeprefix("Value error, ")
    if msg.startswith("config field "):
        return msg
    loc = ""
    for x in e["loc"]:
        if isinstance(x, int):
            loc += f"[{x}]"
        elif not (x in _TYPE_TAGS or "[" in x or x in _model_names()):  # not a union member
            loc += f".{x}"
    return f"config field '{loc.lstrip('.') or '(top level)'}': {msg}"


def parse_config(data: dict, root: str | Path | None = None) -> Config:
    """Validate a configuration mapping; raises :class:`ConfigError`. ``root``: the folder
    relative paths in it (``reference.path``) are read from (default: the working
    directory)."""
    try:
        cfg = Config.model_validate(data, context={"root": root})
    except ValidationError as err:
        raise ConfigError(format_error(err)) from None
    if cfg.sim.duration < cfg.sim.dt:
        raise ConfigError(
            f"config field 'sim.duration': must be at least one step (dt = {cfg.sim.dt:g} s)"
        )
    try:
        check_step(cfg.reference, cfg.sim.dt)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    if cfg.design.sigma_lo > cfg.design.sigma_hi:
        raise ConfigError("config field 'design.sigma_lo': must be <= design.sigma_hi")
    _check_variation(cfg)
    d = cfg.disturbance
    for grp in (("sin_amp", "sin_freq", "sin_phase"), ("gust_t0", "gust_dur", "gust_amp")):
        if len({len(getattr(d, f)) for f in grp}) != 1:
            raise ConfigError(
                f"config field 'disturbance.{grp[1]}': {', '.join(grp)} must have the same length"
            )
    return cfg


def _check_variation(cfg: Config) -> None:
    """m(t) = m + dm sin(.) and I(t) likewise must stay > 0 (else a silent divergence)."""
    d, p = cfg.disturbance, cfg.plant
    if d.dm_amp >= p.m:
        raise ConfigError(
            f"config field 'disturbance.dm_amp': must be < plant.m = {p.m:g} so that m(t) > 0"
        )
    for i, name in enumerate(("Ix", "Iy", "Iz")):
        nominal = getattr(p, name)
        if abs(d.dI_amp[i]) >= nominal:
            raise ConfigError(
                f"config field 'disturbance.dI_amp': |entry {i}| must be < plant.{name} = "
                f"{nominal:g} so that {name}(t) > 0"
            )


def enable_x64_if_needed(cfg: Config) -> None:
    """Switch on ``jax_enable_x64`` if ``cfg`` asks for float64 (a process-wide JAX flag:
    call it at an entry point, before any array is built). Does nothing for float32."""
    if cfg.sim.dtype == "float64" and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)


def read_toml(path: str | Path, what: str = "config file") -> dict:
    """A TOML file as a dict; any problem is a one-line :class:`ConfigError` naming the file
    (``what``: how to call it in the message)."""
    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"{what} '{path}': not found") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{what} '{path}': malformed TOML ({err})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{what} '{path}': not UTF-8 text") from None
    except OSError as err:
        raise ConfigError(f"{what} '{path}': cannot be read ({err.strerror})") from None


def load_config(path: str | Path | None, overrides: dict | None = None) -> Config:
    """Read a TOML file (or none: all defaults), apply ``{"sim.dt": 0.002, ...}`` overrides."""
    data: dict = read_toml(path) if path is not None else {}
    for dotted, value in (overrides or {}).items():
        if value is None:
            continue
        node = data
        *parents, leaf = dotted.split(".")
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"config field '{p}': must be a table")
        node[leaf] = value
    return parse_config(data, None if path is None else Path(path).parent)
