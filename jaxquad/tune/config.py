"""TOML schema of ``jaxquad tune`` (pydantic, ``extra="forbid"``: unknown keys are errors).

:func:`load_tune_config` raises :class:`jaxquad.ConfigError` with one line naming the field
(``config field 'train.seeds': ...``); the CLI turns it into exit status 2. The reference
is ``docs/tuning.md``; ``sweeps/tune_*.toml`` are examples.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

import jaxquad as jq
from jaxquad.config.schema import read_toml

__all__ = ["TuneConfig", "load_tune_config", "parse_tune_config", "GAIN_FIELDS"]

NonNeg = Annotated[int, Field(ge=0)]
PosInt = Annotated[int, Field(gt=0)]
Pos = Annotated[float, Field(gt=0)]
Pair = Annotated[list[float], Field(min_length=2, max_length=2)]
Weights4 = float | Annotated[list[Annotated[float, Field(ge=0)]], Field(min_length=4, max_length=4)]

#: tunable gain fields per controller (every field of its gains NamedTuple)
GAIN_FIELDS = {
    "ptcm": ("lam", "gamma_f", "gamma_g", "gamma_eta", "gamma_alpha", "gamma_mu", "N", "vartheta"),
    "cmtc": ("lam", "gamma_f", "gamma_g", "alpha", "beta", "vartheta"),
}


class _M(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Starts(_M):
    count: PosInt = 1  # K, multi-start
    table2: bool = True  # start 0 is the base gains (Table 2 unless base_config says otherwise)
    init: Literal["perturb", "random"] = "perturb"  # the other starts: perturbed / random search
    perturb: Pair = [0.25, 4.0]  # init = perturb: base x log-uniform multiplier per entry
    learning_rates: list[Pos] | None = None  # per start, cycled; None: optimizer.learning_rate


class Optimizer(_M):
    name: Literal["adam", "adamw", "sgd", "rmsprop", "adabelief", "lion", "nadam"] = "adam"
    learning_rate: Pos = 0.05  # in log-gain units per step
    schedule: Literal["constant", "cosine", "exponential", "warmup_cosine"] = "constant"
    decay: Annotated[float, Field(gt=0, le=1)] = 0.1  # final lr / lr (cosine, exponential)
    clip_norm: Pos = 1.0  # optax.clip_by_global_norm, per start
    iterations: NonNeg = 20
    checkpoint_every: PosInt = 5
    # multipliers of the optax update tried each iteration, forward only, on that
    # iteration's training seeds (the best is taken; include 0 to allow no step); [] = off
    line_search: Annotated[list[Annotated[float, Field(ge=0)]], Field(max_length=16)] = []
    per_channel: bool = False  # line search: pick the multiplier per input channel u1..u4


class Train(_M):
    duration: Pos = 5.0  # s, training horizon
    window: Pair | None = None  # loss window [t0, t1]; default the second half
    dt: Annotated[float, Field(gt=0, lt=0.05)] = 1e-3
    seeds: PosInt = 8  # per iteration (minibatch)
    seed_mode: Literal["stream", "pool"] = "stream"  # fresh seeds each iteration, or fixed
    seed_start: NonNeg = 1000
    remat_block: NonNeg | None = None  # None: ~sqrt(n_steps); 0: step checkpoints only


FamilyOverrides = dict[str, float | int | bool | list[float]]
#: the amplitude ranges that ``validation.stress.scale`` multiplies
STRESS_SCALED = ("gust_amp", "d14_amp", "dm_amp", "dIxy_amp", "dIz_amp")


class Stress(_M):
    """A robustness screen at selection: the candidate sets (every validated iterate, or
    the re-ranked searched sets), best validation loss first, are rolled out with the base
    gains on a harsher family; the first that passes is the result."""

    seeds: NonNeg = 0  # 0: off
    seed_start: NonNeg = 3_000_000
    scale: Pos = 1.0  # x the amplitude ranges gust_amp, d14_amp, dm_amp, dIxy_amp, dIz_amp
    family: FamilyOverrides = {}  # DisturbanceFamily overrides after the scaling
    # on each stressed seed that neither diverges on, a set's chattering index of u_j must
    # be within max_chattering_seed_j x the base gains' on that seed
    max_chattering_seed: Weights4 = float("inf")
    max_extra_diverged: NonNeg = 0  # stressed seeds a set may diverge on beyond the base's
    chunk: PosInt = 4  # candidate sets per evaluate call (with the base gains)


class Validation(_M):
    seeds: PosInt = 16
    seed_start: NonNeg = 1_000_000
    every: PosInt = 5  # iterations between validations (best start, best iterate)
    duration: Pos | None = None  # s; None: the training horizon
    window: Pair | None = None  # loss window; None: the training window (or the 2nd half)
    # hard chattering limit per input u1..u4, as a ratio to the base gains' seed-mean index
    # on the validation seeds and window: a set over it on any input is never picked
    # (validation loss inf; the base gains are returned if no set meets it). None: off
    max_chattering: Weights4 | None = None
    # the same per validation seed: on every seed, a set's index of u_j must be within
    # max_chattering_seed_j x the base gains' index on that seed (catches the rare seed that
    # bursts into chattering, which a seed mean of a few seeds hides). None: off
    max_chattering_seed: Weights4 | None = None
    # a set that diverges on more than this many validation seeds is never picked. None: off
    max_diverged: NonNeg | None = None
    stress: Stress = Stress()


class Loss(_M):
    q: Annotated[list[Annotated[float, Field(ge=0)]], Field(min_length=6, max_length=6)] = [
        1.0
    ] * 6  # per axis z, phi, theta, psi, x, y
    rho_u: Weights4 = 0.0  # x effort (integral of u^2) per input
    rho_c: Weights4 = 0.0  # x du_ms (mean squared input increment) per input
    rho_tv: Weights4 = 0.0  # x max(0, seed-mean chattering index - tv_free) per input
    tv_free: Weights4 = 0.0  # chattering index allowed before rho_tv applies (TV / s)
    rho_d: Annotated[float, Field(ge=0)] = 1.0  # x divergence_penalty
    # tv_free as a ratio to the base gains' chattering index on the same seeds and window
    # (1 = "no more chattering than Table 2"), instead of an absolute TV / s
    tv_relative: bool = False
    # with tv_relative: the hinge seed by seed on the log ratio to the base gains' index on
    # the same seed, rho_tv_j x mean_s max(0, log(c_sj / (tv_free_j c_base_sj))): a seed
    # that bursts into chattering counts log(ratio), not ratio, so one seed in a minibatch
    # does not swamp the tracking terms (rho_tv then per unit of log ratio)
    tv_per_seed: bool = False


class Heldout(_M):
    seeds: NonNeg = 64  # 0: skip the held-out evaluation
    seed_start: NonNeg = 2_000_000
    duration: Pos = 80.0
    window: Pair = [10.0, 80.0]  # tracking_improvement window
    chunk: PosInt = 16  # seeds per evaluate call
    bootstrap: PosInt = 1000
    ci: Annotated[float, Field(gt=0, lt=1)] = 0.95


class Random(_M):
    samples: PosInt = 127  # gain sets in the box (method = "random")
    box: Pair = [0.25, 4.0]  # log-uniform multipliers of the base per entry
    chunk: PosInt = 16  # gain sets per evaluate call
    compose: bool = False  # add the set composed of each input channel's best (search.py)
    rounds: PosInt = 1  # rounds > 1: new samples around the best set so far, box shrunk
    shrink: Annotated[float, Field(gt=0, le=1)] = 0.5  # round k's box: box ** (shrink ** k)
    # the loss the search ranks its sets by (every key of [loss]); None: [loss]. A search
    # ranks hundreds of sets on one minibatch and keeps the best, so it takes the sets that
    # trade the most chattering unless its loss is strict; the gradient loop's steps are
    # judged again on validation, so its loss can be milder (docs/tuning.md)
    loss: Loss | None = None


class TuneConfig(_M):
    controller: Literal["ptcm", "cmtc"] = "ptcm"
    method: Literal["gradient", "random"] = "gradient"
    dtype: Literal["float32", "float64"] = "float32"
    seed: NonNeg = 0  # numpy rng of the start perturbations / random search
    base_config: str | None = None  # simulate config (plant, design, gains to start from)
    variables: dict[str, Literal["all"] | list[str]] = {"lam": "all"}
    bounds: dict[str, Pair] = {}  # absolute box per field, clipped in log space
    family: FamilyOverrides = {}  # DisturbanceFamily overrides
    starts: Starts = Starts()
    optimizer: Optimizer = Optimizer()
    train: Train = Train()
    validation: Validation = Validation()
    loss: Loss = Loss()
    heldout: Heldout = Heldout()
    random: Random = Random()

    @model_validator(mode="after")
    def _check(self):
        fields = GAIN_FIELDS[self.controller]
        if not self.variables:
            raise _Field("variables", "choose at least one gain field")
        for name, axes in self.variables.items():
            if name not in fields:
                raise _Field(f"variables.{name}", f"not a {self.controller} gain ({fields})")
            if axes != "all":
                if not axes:
                    raise _Field(f"variables.{name}", "empty axis list")
                for a in axes:
                    if a not in jq.AXES:
                        raise _Field(f"variables.{name}", f"axis {a!r} not in {jq.AXES}")
                if len(set(axes)) != len(axes):
                    raise _Field(f"variables.{name}", "repeated axis")
        for name, (lo, hi) in self.bounds.items():
            if name not in self.variables:
                raise _Field(f"bounds.{name}", "not a tuned variable")
            if not 0 < lo < hi:
                raise _Field(f"bounds.{name}", "must satisfy 0 < low < high")
        for sec, pair in (("starts.perturb", self.starts.perturb), ("random.box", self.random.box)):
            if not 0 < pair[0] <= pair[1]:
                raise _Field(sec, "must satisfy 0 < low <= high")
        o = self.optimizer
        if o.per_channel and not o.line_search:
            raise _Field("optimizer.per_channel", "needs optimizer.line_search")
        if len(set(o.line_search)) != len(o.line_search):
            raise _Field("optimizer.line_search", "repeated multiplier")
        for sec, loss in (("loss", self.loss), ("random.loss", self.random.loss)):
            if loss is not None and loss.tv_per_seed and not loss.tv_relative:
                raise _Field(f"{sec}.tv_per_seed", f"needs {sec}.tv_relative = true")
        t = self.train
        if t.duration < t.dt:
            raise _Field("train.duration", f"must be at least one step (dt = {t.dt:g} s)")
        w = self.train_window
        if not 0 <= w[0] < w[1] <= t.duration:
            raise _Field("train.window", f"must satisfy 0 <= t0 < t1 <= duration = {t.duration:g}")
        v, vw = self.validation, self.validation_window
        if not 0 <= vw[0] < vw[1] <= self.validation_duration:
            msg = f"must satisfy 0 <= t0 < t1 <= duration = {self.validation_duration:g}"
            raise _Field("validation.window", msg)
        if v.duration is not None and v.duration < t.dt:
            raise _Field("validation.duration", f"must be at least one step (dt = {t.dt:g} s)")
        h = self.heldout
        if not 0 <= h.window[0] < h.window[1] <= h.duration:
            msg = f"must satisfy 0 <= t0 < t1 <= duration = {h.duration:g}"
            raise _Field("heldout.window", msg)
        self._check_seed_ranges()
        try:
            self.disturbance_family()
        except (TypeError, ValueError) as err:
            raise _Field("family", str(err).splitlines()[0]) from None
        try:
            self.stress_family()
        except (TypeError, ValueError) as err:
            raise _Field("validation.stress.family", str(err).splitlines()[0]) from None
        return self

    def _check_seed_ranges(self):
        n_train = self.train.seeds * (
            max(self.optimizer.iterations, 1) if self.train.seed_mode == "stream" else 1
        )
        ranges = {
            "train.seed_start": (self.train.seed_start, n_train),
            "validation.seed_start": (self.validation.seed_start, self.validation.seeds),
            "heldout.seed_start": (self.heldout.seed_start, self.heldout.seeds),
        }
        st = self.validation.stress
        if st.seeds:
            ranges["validation.stress.seed_start"] = (st.seed_start, st.seeds)
        for name, (a, n) in ranges.items():
            if a + n > 2**31:
                raise _Field(name, "seeds must stay below 2**31")
        items = sorted(ranges.items(), key=lambda kv: kv[1][0])
        for (n1, (a1, k1)), (n2, (a2, _)) in zip(items, items[1:], strict=False):
            if a1 + k1 > a2:
                raise _Field(n2, f"seed range overlaps {n1.split('.')[0]}'s [{a1}, {a1 + k1})")

    @property
    def train_window(self) -> tuple[float, float]:
        if self.train.window is None:
            return (self.train.duration / 2, self.train.duration)
        return tuple(self.train.window)

    @property
    def validation_duration(self) -> float:
        v = self.validation.duration
        return self.train.duration if v is None else v

    @property
    def validation_window(self) -> tuple[float, float]:
        v = self.validation
        if v.window is not None:
            return tuple(v.window)
        if v.duration is None:
            return self.train_window
        return (v.duration / 2, v.duration)

    def disturbance_family(self) -> jq.DisturbanceFamily:
        return jq.DisturbanceFamily.from_mapping(self.family)

    def stress_family(self) -> jq.DisturbanceFamily:
        """The family of ``validation.stress``: ``[family]`` with the amplitude ranges
        :data:`STRESS_SCALED` times ``stress.scale``, then ``stress.family``'s overrides."""
        st, fam = self.validation.stress, self.disturbance_family()
        scaled = {f: [st.scale * a for a in getattr(fam, f)] for f in STRESS_SCALED}
        return jq.DisturbanceFamily.from_mapping({**self.family, **scaled, **st.family})


class _Field(ValueError):
    def __init__(self, field, msg):
        super().__init__(f"config field '{field}': {msg}")


def _union_tag(part: str) -> bool:
    return part in ("float", "int", "str", "bool") or "[" in part


def parse_tune_config(data: dict) -> TuneConfig:
    try:
        return TuneConfig.model_validate(data)
    except ValidationError as err:
        errs = err.errors()
        # a union (scalar | list) reports one error per member: prefer one that is not
        # "wrong type", i.e. the member the input was meant for ("[1, -1, 1, 1]": the list)
        e = next((x for x in errs if not x["type"].endswith(("_type", "_parsing"))), errs[0])
        msg = e["msg"].removeprefix("Value error, ")
        if msg.startswith("config field "):
            raise jq.ConfigError(msg) from None
        # drop pydantic's union-member tags ("float", "list[...]") from the field path
        parts = [str(x) for x in e["loc"] if not _union_tag(str(x))]
        loc = ".".join(parts) or "(top level)"
        raise jq.ConfigError(f"config field '{loc}': {msg}") from None


def load_tune_config(path: str | Path) -> TuneConfig:
    cfg = parse_tune_config(read_toml(path))
    if cfg.base_config is not None:
        base = Path(cfg.base_config)
        if not base.is_absolute():
            base = Path(path).parent / base
        jq.load_config(base)  # validate now (ConfigError names its field)
        cfg.base_config = str(base)
    return cfg
