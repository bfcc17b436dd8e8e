"""TOML schema of ``jaxquad tune`` (pydantic, ``extra="forbid"``: unknown keys are errors).

Every section is optional: ``TuneConfig()`` is the default problem (PTCM; lam, gamma_f,
gamma_eta, gamma_alpha, gamma_mu on all axes; separable CMA-ES; 80 generations; the
command filter at 60 rad/s).
:func:`load_tune_config` raises :class:`jaxquad.ConfigError` with one line naming the field
(``config field 'train.seeds': ...``); the CLI turns it into exit status 2. Reference:
docs/tuning.md.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, ValidationError, model_validator

from jaxquad.config.schema import (
    Config,
    ConfigError,
    format_error,
    load_config,
    read_toml,
)
from jaxquad.config.sections import FieldError as _Field
from jaxquad.config.sections import Strict as _M
from jaxquad.config.sections import absolute_path, with_reference
from jaxquad.control import registry
from jaxquad.control.params import AXES
from jaxquad.jobs.record import drop_none, to_toml
from jaxquad.plant.family import DisturbanceFamily, check_family
from jaxquad.plant.scenario import paper_scenario

__all__ = [
    "DEFAULT_VARIABLES",
    "GAIN_FIELDS",
    "PROBLEM_DESIGN",
    "STRESS_SCALED",
    "TuneConfig",
    "load_tune_config",
    "mission_config",
    "missions",
    "parse_budget",
    "parse_tune_config",
    "resolved_text",
]

NonNeg = Annotated[int, Field(ge=0)]
PosInt = Annotated[int, Field(gt=0)]
Pos = Annotated[float, Field(gt=0)]
Pair = Annotated[list[float], Field(min_length=2, max_length=2)]
Frac = Annotated[float, Field(gt=0, lt=1)]

#: the tuning problem's design where base_config and [design] say nothing: the command
#: filter of Eq. 10's phi_d, theta_d at 60 rad/s, not simulate's 40 (docs/tuning.md, "The
#: command filter at 60 rad/s, and the screen walks back")
PROBLEM_DESIGN = {"filter_omega": 60.0}
#: tunable gain fields per controller (every field of its gains NamedTuple)
GAIN_FIELDS = {name: gains._fields for name, gains in registry.GAINS.items()}
#: the default decision variables: the sliding slopes and the learning rates, all axes
DEFAULT_VARIABLES = {
    "ptcm": ("lam", "gamma_f", "gamma_eta", "gamma_alpha", "gamma_mu"),
    "cmtc": ("lam", "gamma_f", "alpha", "beta"),
}
#: the amplitude ranges a stress scale multiplies (training, validation and test draws)
STRESS_SCALED = ("gust_amp", "d14_amp", "dm_amp", "dIxy_amp", "dIz_amp")
INPUTS = ("u1", "u2", "u3", "u4")


#: where the start-up window of ``objective.startup_ratio`` and of the test's default
#: ``heldout.startup`` begins: after the response to the initial error, which every gain set
#: shares (docs/tuning.md, "The start-up, outside every window")
STARTUP_FROM = 0.5


class Objective(_M):
    """minimise ``risk`` of the per-seed position mean square subject to the chattering and
    divergence constraints (docs/tuning.md, "The problem")."""

    risk: Literal["mean", "cvar", "quantile"] = "mean"
    alpha: Frac = 0.9  # cvar: mean of the worst 1 - alpha of the seeds; quantile: its level
    constrained: list[Literal["u1", "u2", "u3", "u4"]] = ["u2", "u3", "u4"]
    tolerance: Annotated[float, Field(ge=0, le=1)] = 0.02  # seed-mean index <= (1 + tol) x base
    max_seed_ratio: Annotated[float, Field(gt=1)] = 3.0  # per stressed seed, index / base's
    # off (None) by default: a limit on the seed-mean chattering index of the constrained
    # inputs over the start-up, 0.5 s to the window's start (STARTUP_FROM), over the base's
    # on the same nominal draws; CMA-ES and random search (docs/tuning.md, "The start-up, ...")
    startup_ratio: Annotated[float, Field(gt=0)] | None = None


class Train(_M):
    duration: Pos = 20.0  # s
    window: Pair = [10.0, 20.0]  # the objective's window
    dt: Annotated[float, Field(gt=0, lt=0.05)] = 1e-3
    seeds: PosInt = 16  # fresh seeds each generation
    seed_start: NonNeg = 1000
    scales: Annotated[list[Pos], Field(min_length=1, max_length=16)] = [1.0, 1.2]  # cycled
    # more draws per generation over the validation horizon and window, with the amplitudes
    # x the largest of scales: a set's per-seed bursts and divergences grow over 50-80 s
    # under stress, which a 20-s rollout cannot show (docs/tuning.md, "Measured")
    long: NonNeg = 4
    # more long draws per generation: the training draws that broke the most sets when last
    # run (a set diverged or chattered above max_seed_ratio x the base), replayed until no
    # set fails them; fresh seeds while there are fewer. Such draws are rare (~1 in 6 seeds)
    # and shared by the sets that fail (docs/tuning.md, "Hard draws")
    replay: NonNeg = 2

    @property
    def draws(self) -> int:
        """Seeds a generation consumes: short, long and replay slots."""
        return self.seeds + self.long + self.replay


class Validation(_M):
    seeds: PosInt = 16  # each run nominal and with the amplitudes x scale
    seed_start: NonNeg = 1_000_000
    duration: Pos = 80.0
    window: Pair = [10.0, 80.0]
    scale: Pos = 1.2
    every: PosInt = 1  # generations between validations (1: the pick sees every generation)
    # the screen of the pick: the feasible validated sets, best first, against every
    # constraint again on seeds the pick was not chosen on: no divergence and max_seed_ratio
    # on screen_seeds more seeds at x scale, the seed-mean limit on the first screen_nominal
    # of them (at most all) flown nominal. The first set that meets them is the result.
    # 0: off (docs/tuning.md, "The screen checks every constraint again")
    screen_seeds: NonNeg = 512
    screen_nominal: NonNeg = 64
    # the seed-mean re-check passes when the one-sided upper bound of this confidence on
    # the ratio is within the limit (0.5: the ratio itself, no margin; docs/tuning.md,
    # "The screen checks every constraint again")
    screen_confidence: Annotated[float, Field(ge=0.5, lt=1)] = 0.5
    screen_candidates: PosInt = 24  # at most this many are screened (in chunks of 4)
    # each candidate is screened walked back toward the base gains, theta0 + t (theta -
    # theta0), at these t in this order; the first (set, t) that passes is the result
    # ([1.0]: the sets themselves; docs/tuning.md, "The command filter at 60 rad/s, and the
    # screen walks back")
    screen_walk: Annotated[list[Annotated[float, Field(gt=0, le=1)]], Field(min_length=1)] = [
        1.0, 0.9, 0.8, 0.7,
    ]  # fmt: skip


class Heldout(_M):
    seeds: NonNeg = 64  # 0: skip the test evaluation
    seed_start: NonNeg = 2_000_000
    duration: Pos = 80.0
    window: Pair = [10.0, 80.0]
    # reported, never constrained: heldout.json "startup" over [t0, t1]; default (None):
    # [0.5, window[0]], the start-up after the response to the initial error (its first
    # 0.5 s, which every gain set shares; none if window[0] <= 0.5); [] turns it off
    startup: Annotated[list[float], Field(max_length=2)] | None = None
    scales: list[Pos] = [1.2, 1.5]  # stressed sections, same seeds
    chunk: PosInt = 32  # seeds per evaluate call
    bootstrap: PosInt = 1000
    ci: Frac = 0.95
    # more test missions, each a [reference] table as in a simulate config (a kind and its
    # parameters, or family = true with ranges): heldout.json "missions", same seeds and
    # scales; the top-level sections are on the training mission (`reference`)
    missions: dict[str, dict] | None = None

    def startup_window(self) -> tuple[float, float] | None:
        """The start-up window ``(t0, t1)`` of ``startup``, or None (no start-up section)."""
        if self.startup is None:
            t0 = STARTUP_FROM
            return (t0, self.window[0]) if self.window[0] > t0 else None
        return tuple(self.startup) if self.startup else None


class CMAES(_M):
    popsize: Annotated[int, Field(ge=4)] = 32  # docs/tuning.md, "32 sets a generation"
    sigma: Pos = 0.5  # initial step size, log-gain units
    diagonal: bool = True  # separable CMA-ES: diagonal covariance, ~10x faster variance learning


class Random(_M):
    popsize: PosInt = 16  # Sobol points per generation
    box: Pair = [0.25, 4.0]  # multipliers of the base gains per entry


class Gradient(_M):
    optimizer: Literal["adam", "sgd", "adabelief", "nadam"] = "adam"
    learning_rate: Pos = 0.03  # log-gain units per step
    clip_norm: Pos = 1.0
    penalty: Pos = 10.0  # augmented Lagrangian mu
    dual_step: Pos = 1.0  # multiplier step per unit of g after each gradient step
    remat_block: NonNeg | None = None  # None: 0 up to 2^21 draw-steps, else ~sqrt(steps)


class Hybrid(_M):
    # "inject": CMA-ES throughout, each generation's population carrying a step along the
    # natural gradient of the augmented Lagrangian at its mean (pycma's inject);
    # "switch": CMA-ES for `switch` of the budget, then the gradient loop from its mean
    mode: Literal["switch", "inject"] = "switch"
    switch: Frac = 0.7  # mode "switch": share of the generations' budget CMA-ES gets
    start: NonNeg = 2  # mode "inject": first generation with a gradient
    length: Annotated[float, Field(gt=0, le=1)] = 0.5  # "inject": Mahalanobis length / sqrt(n)


class TuneConfig(_M):
    controller: Literal[registry.CONTROLLERS] = "ptcm"
    method: Literal["cmaes", "gradient", "random", "hybrid"] = "cmaes"
    budget: str = "80g"  # generations ("80g": not tied to CPU speed) or wall clock ("10m")
    dtype: Literal["float32", "float64"] = "float32"
    seed: NonNeg = 0  # rng of the strategy
    base_config: str | None = None  # simulate config (plant, design, the base gains)
    # the design the gains are tuned for: [design] fields of a simulate config, over
    # base_config's, over PROBLEM_DESIGN (the command filter at 60 rad/s); gains.toml
    # records them (docs/tuning.md, "The command filter at 60 rad/s, and the screen walks back")
    design: dict[str, float | list[float]] | None = None
    variables: dict[str, Literal["all"] | list[str]] | None = None  # None: DEFAULT_VARIABLES
    box: Pair = [0.01, 100.0]  # search box: multipliers of the base per entry
    bounds: dict[str, Pair] = {}  # absolute box per field (intersected with box)
    family: dict[str, float | int | bool | list[float]] = {}  # DisturbanceFamily overrides
    # the training mission (train, validation, screen, the top-level test sections): a
    # [reference] table as in a simulate config; None: base_config's (the Section 5 helix)
    reference: dict | None = None
    objective: Objective = Objective()
    train: Train = Train()
    validation: Validation = Validation()
    heldout: Heldout = Heldout()
    cmaes: CMAES = CMAES()
    random: Random = Random()
    gradient: Gradient = Gradient()
    hybrid: Hybrid = Hybrid()

    @model_validator(mode="after")
    def _check(self):
        fields = GAIN_FIELDS[self.controller]
        if self.variables is None:
            self.variables = {f: "all" for f in DEFAULT_VARIABLES[self.controller]}
        if not self.variables:
            raise _Field("variables", "choose at least one gain field")
        for name, axes in self.variables.items():
            if name not in fields:
                raise _Field(f"variables.{name}", f"not a {self.controller} gain ({fields})")
            if axes != "all":
                if not axes:
                    raise _Field(f"variables.{name}", "empty axis list")
                for a in axes:
                    if a not in AXES:
                        raise _Field(f"variables.{name}", f"axis {a!r} not in {AXES}")
                if len(set(axes)) != len(axes):
                    raise _Field(f"variables.{name}", "repeated axis")
        if not 0 < self.box[0] < 1 < self.box[1]:
            raise _Field("box", "must satisfy 0 < low < 1 < high (multipliers of the base)")
        for name, (lo, hi) in self.bounds.items():
            if name not in self.variables:
                raise _Field(f"bounds.{name}", "not a tuned variable")
            if not 0 < lo < hi:
                raise _Field(f"bounds.{name}", "must satisfy 0 < low < high")
        if not 0 < self.random.box[0] <= 1 <= self.random.box[1]:
            raise _Field("random.box", "must satisfy 0 < low <= 1 <= high")
        try:
            parse_budget(self.budget)
        except ValueError as err:
            raise _Field("budget", str(err)) from None
        for label in self.heldout.missions or {}:
            if not re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9_.-]*", label):
                msg = "a mission label is letters, digits, '_', '-' or '.'"
                raise _Field(f"heldout.missions.{label}", msg)
        if len(set(self.objective.constrained)) != len(self.objective.constrained):
            raise _Field("objective.constrained", "repeated input")
        for sec in ("train", "validation", "heldout"):
            s = getattr(self, sec)
            if s.duration < self.train.dt:
                msg = f"must be at least one step (dt = {self.train.dt:g} s)"
                raise _Field(f"{sec}.duration", msg)
            if not 0 <= s.window[0] < s.window[1] <= s.duration:
                msg = f"must satisfy 0 <= t0 < t1 <= duration = {s.duration:g}"
                raise _Field(f"{sec}.window", msg)
        if self.objective.startup_ratio is not None:
            if self.method in ("gradient", "hybrid"):
                msg = "a start-up limit is for method cmaes or random (no Lagrangian term)"
                raise _Field("objective.startup_ratio", msg)
            for sec in ("train", "validation"):
                if getattr(self, sec).window[0] <= STARTUP_FROM:
                    msg = f"needs {sec}.window to start after {STARTUP_FROM:g} s"
                    raise _Field("objective.startup_ratio", msg)
        st = self.heldout.startup
        if st and (len(st) != 2 or not 0 <= st[0] < st[1] <= self.heldout.duration):
            msg = f"[] or [t0, t1] with 0 <= t0 < t1 <= duration = {self.heldout.duration:g}"
            raise _Field("heldout.startup", msg)
        self._check_seed_ranges()
        try:
            fam = self.disturbance_family()
        except (TypeError, ValueError) as err:
            raise _Field("family", str(err).splitlines()[0]) from None
        scales = {
            "train.scales": max(self.train.scales),
            "validation.scale": self.validation.scale,
            "heldout.scales": max(self.heldout.scales, default=1.0),
        }
        for name, s in scales.items():
            try:
                check_family(scaled_family(fam, s), paper_scenario())
            except ValueError as err:
                msg = f"x {s:g} makes {str(err).split('.', 1)[1]} (mass or inertia <= 0)"
                raise _Field(name, msg) from None
        return self

    def _check_seed_ranges(self):
        v, h = self.validation, self.heldout
        ranges = {
            # generation g draws train.seed_start + g * train.draws + arange(draws); the
            # run stops before the stream reaches validation.seed_start (study.py)
            "train.seed_start": (self.train.seed_start, self.train.draws),
            "validation.seed_start": (v.seed_start, v.seeds + v.screen_seeds),
            "heldout.seed_start": (h.seed_start, h.seeds),
        }
        for name, (a, n) in ranges.items():
            if a + n > 2**31:
                raise _Field(name, "seeds must stay below 2**31")
        items = sorted(ranges.items(), key=lambda kv: kv[1][0])
        for (n1, (a1, k1)), (n2, (a2, _)) in zip(items, items[1:], strict=False):
            if a1 + k1 > a2:
                raise _Field(n2, f"seed range overlaps {n1.split('.')[0]}'s [{a1}, {a1 + k1})")

    def startup_window(self, section: str) -> tuple[float, float] | None:
        """A section's start-up window, the rollout's second: the test's report
        (``heldout.startup``); training's and validation's constraint
        (``objective.startup_ratio``: ``STARTUP_FROM`` to the section's window); else None."""
        if section == "heldout":
            return self.heldout.startup_window()
        if self.objective.startup_ratio is None:
            return None
        return (STARTUP_FROM, getattr(self, section).window[0])

    def disturbance_family(self) -> DisturbanceFamily:
        return DisturbanceFamily.from_mapping(self.family)

    @property
    def constrained_inputs(self) -> tuple[int, ...]:
        return tuple(INPUTS.index(u) for u in self.objective.constrained)


def scaled_family(family: DisturbanceFamily, scale: float) -> DisturbanceFamily:
    """``family`` with the amplitude ranges :data:`STRESS_SCALED` times ``scale``."""
    if scale == 1.0:
        return family
    return dataclasses.replace(
        family, **{f: tuple(scale * a for a in getattr(family, f)) for f in STRESS_SCALED}
    )


_BUDGET = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*(s|m|h|g)\s*$")


def parse_budget(text: str) -> tuple[str, float]:
    """``("seconds", x)`` or ``("generations", n)`` of a budget string: ``"90s"``,
    ``"10m"``, ``"1.5h"`` (wall clock, compilation and the test evaluation included) or
    ``"80g"`` (generations: the same result on every machine)."""
    m = _BUDGET.match(str(text))
    if m is None:
        raise ValueError(f"{text!r}: give a number and a unit, s / m / h (wall clock) or g")
    x, unit = float(m.group(1)), m.group(2)
    if x <= 0:
        raise ValueError(f"{text!r}: must be > 0")
    if unit == "g":
        if x != int(x):
            raise ValueError(f"{text!r}: generations must be a whole number")
        return "generations", int(x)
    return "seconds", x * {"s": 1, "m": 60, "h": 3600}[unit]


def parse_tune_config(data: dict) -> TuneConfig:
    try:
        return TuneConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_error(err)) from None


def resolved_text(cfg: TuneConfig) -> str:
    """The configuration with every default filled in, as kept in ``DIR/config.toml`` and
    checked on ``--resume``; ``budget`` left out (a resumed run may be given another)."""
    return to_toml(drop_none(cfg.model_dump(mode="json", exclude={"budget"})))


def missions(cfg: TuneConfig) -> dict[str, dict]:
    """The test missions by label: ``heldout.missions`` (empty without)."""
    return dict(cfg.heldout.missions or {})


def problem_design(cfg: TuneConfig, base: dict) -> dict:
    """The ``[design]`` the gains are tuned for: the tune config's ``design`` over the base
    config mapping ``base``'s, over :data:`PROBLEM_DESIGN`."""
    return {**PROBLEM_DESIGN, **base.get("design", {}), **(cfg.design or {})}


def mission_config(cfg: TuneConfig, reference: dict | None, field: str = "reference") -> Config:
    """The simulate :class:`~jaxquad.config.Config` of ``base_config`` with its
    ``[reference]`` replaced by ``reference`` (``None``: kept) and the tuner's dtype and
    step (:func:`jaxquad.config.sections.with_reference`)."""
    data = {} if cfg.base_config is None else read_toml(cfg.base_config)
    data["sim"] = {**data.get("sim", {}), "dtype": cfg.dtype, "dt": cfg.train.dt}
    data["design"] = problem_design(cfg, data)
    root = None if cfg.base_config is None else Path(cfg.base_config).parent
    return with_reference(data, reference, field, root)


def load_tune_config(path: str | Path | None, overrides: dict | None = None) -> TuneConfig:
    """The :class:`TuneConfig` of a TOML file (``None``: the default problem), with
    top-level ``overrides`` (e.g. the CLI's ``--controller``, ``--method``, ``--budget``).
    The base config, the training mission and every test mission are validated here."""
    data = {} if path is None else read_toml(path)
    data.update({k: v for k, v in (overrides or {}).items() if v is not None})
    cfg = parse_tune_config(data)
    root = Path(".") if path is None else Path(path).parent
    if cfg.base_config is not None:
        base = Path(cfg.base_config)
        if not base.is_absolute():
            base = root / base
        load_config(base)  # validate now (ConfigError names its field)
        cfg.base_config = str(base)
    base = {} if cfg.base_config is None else read_toml(cfg.base_config)
    cfg.design = problem_design(cfg, base)  # (the resolved config shows it)
    absolute_path(cfg.reference, root)
    mission_config(cfg, cfg.reference)
    for label, section in missions(cfg).items():
        absolute_path(section, root)
        mission_config(cfg, section, f"heldout.missions.{label}")
    return cfg
