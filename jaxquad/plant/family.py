"""Families of disturbance scenarios drawn from a seed: D(t), d1/d4, mass/inertia, X(0), noise.

A :class:`DisturbanceFamily` holds static Python floats (ranges); :func:`sample_scenario` turns
one ``jax.random`` key and a base :class:`~jaxquad.plant.scenario.Scenario` into one realisation
with the same tree structure for every key (slot counts fixed by the family), so realisations
can be vmapped. Seed ``k`` always gives ``jax.random.key(k)`` (:func:`keys_from_seeds`) and each
component draws from ``fold_in(key, tag)`` with its own fixed tag, so a realisation depends on
the seed only, never on the batch it is drawn in.

Every distribution (``U(a, b)`` uniform, independent across slots and components; defaults
in brackets):

* turbulence, ``K = n_sines`` [8] sinusoids ``sum_k a_k sin(w_k t + p_k)``: band edges
  ``e = geomspace(*turb_band, K + 1)`` [band 0.1-10 rad/s]; frequency
  ``w_k = exp(U(log e_k, log e_k+1))`` (log-uniform in bin k); phase ``p_k ~ U(0, 2 pi)``;
  scale ``sigma ~ U(*turb_sigma)`` [U(0.1, 0.3)]; amplitudes from the Dryden form
  ``S(w) = (2 tau / pi) / (1 + (tau w)^2)`` (unit variance, ``tau = turb_tau`` [1 s], i.e.
  L/V): ``a_k = sigma sqrt(2 S(w_k) (e_k+1 - e_k))`` (RMS about sigma), then all scaled
  by ``min(1, turb_max / sum_k a_k)`` [turb_max 0.9], so ``|turbulence| <= turb_max``;
* ``G = n_gusts`` [4] 1-cosine gusts, stratified over the horizon ``H`` [80 s]: gust ``j``
  lives in slot ``[j H / G, (j + 1) H / G)``, duration ``T_j ~ U(*gust_dur)`` [U(1, 4) s,
  at most H / G], onset ``t0_j ~ U(j H / G, (j + 1) H / G - T_j)``, peak
  ``|A_j| ~ U(*gust_amp)`` [U(0.2, 0.6)] with a random sign (+/- with probability 1/2). Gusts
  never overlap, so ``|gusts| <= gust_amp[1]`` and
  ``|D(t)| <= d_bound = turb_max + gust_amp[1]`` [1.5, the bound of the paper default];
* d1, d4 sinusoids (independently): amplitude ``U(*d14_amp)`` [U(1, 2)], frequency
  ``U(*d14_freq)`` [U(0.25, 1) rad/s], phase ``U(*d14_phase)`` [U(0, 2 pi)]; so
  ``|d1|, |d4 + 0.15 psi| <= d14_amp[1]``; the damping terms of d2..d4 are kept from the base;
* mass / inertia variation ``p + amp sin(freq t + phase)``: ``dm_amp ~ U(*dm_amp)``
  [U(0.6, 1.8) kg], ``dI_amp ~ U(*dIxy_amp)`` [U(0.35e-2, 1.05e-2) kg m^2] for Ix and Iy
  (independently), ``U(*dIz_amp)`` [U(0.5e-2, 1.5e-2) kg m^2] for Iz, one
  ``freq ~ U(*var_freq)`` [U(0.5, 2) rad/s] and ``phase ~ U(*var_phase)`` [U(0, 2 pi)]
  shared by all four. :func:`check_family` requires ``m - dm_amp[1] > 0`` and likewise for
  the inertias, so the true mass and inertias stay positive (>= 1.0 kg with the defaults);
* initial state: ``z, x, y`` of ``x0`` plus ``U(-x0_pos, x0_pos)`` m, ``phi, theta, psi`` plus
  ``U(-x0_ang, x0_ang)`` rad [both 0: X(0) of the base]; rates unchanged;
* measurement noise: ``noise_std`` is ``noise_pos`` (z, x, y), ``noise_ang`` (phi, theta, psi),
  ``noise_vel``, ``noise_rate`` for the rates [all 0] (static, not random); ``noise_key`` is
  the key data of ``fold_in(key, 6)``. Noise only acts under ``SimConfig(noise=True)``;
* the mission, if the base's reference is a
  :class:`~jaxquad.plant.references.ReferenceFamily`: drawn from ``fold_in(key, 7)``
  (:mod:`jaxquad.plant.references.family`; also under ``deterministic=True``).

All draws use float32 uniform bits, cast to the base's dtype, so a seed gives the same
realisation (to rounding) in float32 and float64.

``DisturbanceFamily(deterministic=True)`` is the paper member: the base's D(t), d1/d4,
variation and X(0) are kept for every key (with the default zero noise the result *is* the
base, e.g. :func:`~jaxquad.plant.scenario.paper_scenario` exactly).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from jaxquad.numerics.unrolled import axis_sum
from jaxquad.plant.disturbance import Disturbance, Variation
from jaxquad.plant.references import ReferenceFamily, start_state
from jaxquad.plant.references import draw as draw_mission
from jaxquad.plant.references.family import REFERENCE_TAG
from jaxquad.plant.scenario import Scenario

__all__ = [
    "DisturbanceFamily",
    "FamilyRanges",
    "FamilyStructure",
    "RANGE_FIELDS",
    "sample_scenario",
    "draw_reference",
    "keys_from_seeds",
    "check_family",
    "dryden",
]

TWO_PI = 2 * math.pi
_TURB, _GUST, _D14, _VAR, _X0, _NOISE = range(1, 7)  # fold_in tags, one per component


#: the numeric (sweepable) fields of a family; the rest is structure (static)
RANGE_FIELDS = (
    "horizon",
    "turb_band",
    "turb_tau",
    "turb_sigma",
    "turb_max",
    "gust_amp",
    "gust_dur",
    "d14_amp",
    "d14_freq",
    "d14_phase",
    "dm_amp",
    "dIxy_amp",
    "dIz_amp",
    "var_freq",
    "var_phase",
    "x0_pos",
    "x0_ang",
    "noise_pos",
    "noise_ang",
    "noise_vel",
    "noise_rate",
)


class FamilyRanges(NamedTuple):
    """The numeric fields of a :class:`DisturbanceFamily` as traced arrays (a pytree): a sweep
    over disturbance amplitudes or ranges changes these values, never the compiled program.
    Pairs ``(low, high)`` are (2,) arrays, the rest scalars (:meth:`DisturbanceFamily.ranges`).
    """

    horizon: Array
    turb_band: Array
    turb_tau: Array
    turb_sigma: Array
    turb_max: Array
    gust_amp: Array
    gust_dur: Array
    d14_amp: Array
    d14_freq: Array
    d14_phase: Array
    dm_amp: Array
    dIxy_amp: Array
    dIz_amp: Array
    var_freq: Array
    var_phase: Array
    x0_pos: Array
    x0_ang: Array
    noise_pos: Array
    noise_ang: Array
    noise_vel: Array
    noise_rate: Array


@dataclasses.dataclass(frozen=True)
class FamilyStructure:
    """The static part of a family: what changes the shapes or the program."""

    deterministic: bool
    n_sines: int
    n_gusts: int
    has_noise: bool


@dataclasses.dataclass(frozen=True)
class DisturbanceFamily:
    """Ranges of a scenario family (static, hashable). Pairs are ``(low, high)`` of U(low, high)."""

    deterministic: bool = False
    horizon: float = 80.0  # s, H: the gusts are spread over [0, H)
    n_sines: int = 8  # K, turbulence sinusoids
    turb_band: tuple[float, float] = (0.1, 10.0)  # rad/s
    turb_tau: float = 1.0  # s, Dryden time scale L/V
    turb_sigma: tuple[float, float] = (0.1, 0.3)
    turb_max: float = 0.9  # bound on sum_k a_k
    n_gusts: int = 4  # G
    gust_amp: tuple[float, float] = (0.2, 0.6)  # |peak|
    gust_dur: tuple[float, float] = (1.0, 4.0)  # s
    d14_amp: tuple[float, float] = (1.0, 2.0)
    d14_freq: tuple[float, float] = (0.25, 1.0)  # rad/s
    d14_phase: tuple[float, float] = (0.0, TWO_PI)
    dm_amp: tuple[float, float] = (0.6, 1.8)  # kg
    dIxy_amp: tuple[float, float] = (0.35e-2, 1.05e-2)  # kg m^2
    dIz_amp: tuple[float, float] = (0.5e-2, 1.5e-2)  # kg m^2
    var_freq: tuple[float, float] = (0.5, 2.0)  # rad/s
    var_phase: tuple[float, float] = (0.0, TWO_PI)
    x0_pos: float = 0.0  # m
    x0_ang: float = 0.0  # rad
    noise_pos: float = 0.0  # m
    noise_ang: float = 0.0  # rad
    noise_vel: float = 0.0  # m/s
    noise_rate: float = 0.0  # rad/s

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, list):  # keep the family hashable (it keys compiled programs)
                object.__setattr__(self, f.name, v := tuple(v))
            if isinstance(v, tuple) and not (len(v) == 2 and v[0] <= v[1]):
                raise ValueError(f"DisturbanceFamily.{f.name} must be (low, high), low <= high")
            if isinstance(v, float | int) and not isinstance(v, bool) and v < 0:
                raise ValueError(f"DisturbanceFamily.{f.name} must be >= 0, got {v}")
        if not 0 < self.turb_band[0] <= self.turb_band[1]:
            raise ValueError("DisturbanceFamily.turb_band must satisfy 0 < low <= high")
        if self.gust_dur[0] <= 0 or (
            self.n_gusts and self.gust_dur[1] > self.horizon / self.n_gusts
        ):
            raise ValueError("DisturbanceFamily.gust_dur must lie in (0, horizon / n_gusts]")
        if self.x0_ang >= math.pi / 2:
            raise ValueError("DisturbanceFamily.x0_ang must be < pi / 2")

    @property
    def d_bound(self) -> float:
        """Bound on ``|D(t)|`` of every realisation: ``turb_max + gust_amp[1]``."""
        return self.turb_max + (self.gust_amp[1] if self.n_gusts else 0.0)

    @property
    def has_noise(self) -> bool:
        return any((self.noise_pos, self.noise_ang, self.noise_vel, self.noise_rate))

    @classmethod
    def from_mapping(cls, fields: dict) -> DisturbanceFamily:
        """A family from a TOML table: unknown keys raise ``ValueError``; lists -> pairs."""
        known = {f.name for f in dataclasses.fields(cls)}
        for k in fields:
            if k not in known:
                raise ValueError(f"unknown DisturbanceFamily field {k!r}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})

    @property
    def structure(self) -> FamilyStructure:
        """The static part (slot counts, deterministic, noise on/off)."""
        return FamilyStructure(self.deterministic, self.n_sines, self.n_gusts, self.has_noise)

    def ranges(self, dtype=jnp.float32) -> FamilyRanges:
        """The numeric part as traced arrays (a sweep varies these without recompiling)."""
        return FamilyRanges(*(jnp.asarray(getattr(self, f), dtype) for f in RANGE_FIELDS))


def dryden(w, tau):
    """Unit-variance one-sided Dryden spectrum ``S(w) = (2 tau / pi) / (1 + (tau w)^2)``."""
    return (2 * tau / math.pi) / (1 + (tau * w) ** 2)


def keys_from_seeds(seeds) -> Array:
    """Typed keys ``jax.random.key(seed)`` per seed (int array (N,), 0 <= seed < 2^31)."""
    return jax.vmap(jax.random.key)(jnp.asarray(seeds, jnp.int32))


def check_family(family: DisturbanceFamily, base: Scenario) -> None:
    """Raise ``ValueError`` if the family's variations could make mass or inertia <= 0."""
    p = base.plant
    for name, nominal, hi in [
        ("dm_amp", p.m, family.dm_amp[1]),
        ("dIxy_amp", min(float(p.Ix), float(p.Iy)), family.dIxy_amp[1]),
        ("dIz_amp", p.Iz, family.dIz_amp[1]),
    ]:
        if not family.deterministic and hi >= float(nominal):
            raise ValueError(f"DisturbanceFamily.{name} high {hi} >= nominal {float(nominal)}")


def _u(key, lohi, shape, dtype):
    """``U(lo, hi)`` in ``dtype`` from float32 uniform bits (same draw in float32 and float64);
    ``lohi`` a (2,) array or pair (traced or not)."""
    u = jax.random.uniform(key, shape, jnp.float32).astype(dtype)
    lohi = jnp.asarray(lohi, dtype)
    lo, hi = lohi[0], lohi[1]
    return lo + (hi - lo) * u


def _turbulence(key, n_sines: int, r: FamilyRanges, dtype):
    k_sig, k_w, k_p = jax.random.split(key, 3)
    band = jnp.log(r.turb_band)
    edges = jnp.exp(jnp.linspace(band[0], band[1], n_sines + 1))
    logs = jnp.log(edges)
    w = jnp.exp(_u(k_w, jnp.stack([logs[:-1], logs[1:]]), (n_sines,), dtype))
    sigma = _u(k_sig, r.turb_sigma, (), dtype)
    amp = sigma * jnp.sqrt(2 * dryden(w, r.turb_tau) * jnp.diff(edges))
    denom = jnp.maximum(axis_sum(amp, 0) if n_sines else jnp.zeros((), dtype), r.turb_max)
    scale = jnp.minimum(1.0, r.turb_max / jnp.where(denom > 0, denom, 1.0))
    amp = amp * jnp.where(r.turb_max > 0, scale, 0.0)
    return amp, w, _u(k_p, (0.0, TWO_PI), (n_sines,), dtype)


def _gusts(key, n_gusts: int, r: FamilyRanges, dtype):
    k_d, k_t, k_a, k_s = jax.random.split(key, 4)
    slot = r.horizon / n_gusts if n_gusts else r.horizon
    dur = _u(k_d, r.gust_dur, (n_gusts,), dtype)
    start = jnp.arange(n_gusts, dtype=dtype) * slot
    t0 = start + _u(k_t, (0.0, 1.0), (n_gusts,), dtype) * (slot - dur)
    sign = jnp.where(jax.random.bernoulli(k_s, 0.5, (n_gusts,)), 1.0, -1.0).astype(dtype)
    return t0, dur, sign * _u(k_a, r.gust_amp, (n_gusts,), dtype)


def draw_reference(key: Array, base: Scenario) -> Scenario:
    """``base`` with its reference drawn, if it is a
    :class:`~jaxquad.plant.references.ReferenceFamily`, from ``fold_in(key, REFERENCE_TAG)``
    (:func:`~jaxquad.plant.references.draw`), and then, with the family's ``flying_start``,
    X(0) = :func:`~jaxquad.plant.references.start_state` of the drawn mission; else
    ``base`` itself."""
    fam = base.reference
    if not isinstance(fam, ReferenceFamily):
        return base
    ref = draw_mission(fam, jax.random.fold_in(key, REFERENCE_TAG))
    ref = jax.tree.map(lambda a: a.astype(base.x0.dtype), ref)
    x0 = start_state(ref).astype(base.x0.dtype) if fam.flying_start else base.x0
    return base._replace(reference=ref, x0=x0)


def sample_scenario(
    key: Array,
    base: Scenario,
    family: DisturbanceFamily | FamilyStructure,
    ranges: FamilyRanges | None = None,
) -> Scenario:
    """One realisation of a family around ``base`` (typed key; dtype of ``base.x0``).

    ``family``: a :class:`DisturbanceFamily`, or its :attr:`~DisturbanceFamily.structure`
    with the numbers in ``ranges`` (traced: :meth:`DisturbanceFamily.ranges`; given, they
    override the family's). Plant, reference and damping terms come from ``base``; D(t) has
    ``n_sines`` sinusoid and ``n_gusts`` gust slots. Distributions: the module docstring.
    A reference family in ``base`` is drawn first (:func:`draw_reference`: its own key,
    whatever the disturbance family; X(0) of the drawn mission, then the family's spread).
    """
    dtype = base.x0.dtype
    base = draw_reference(key, base)
    if isinstance(family, DisturbanceFamily):
        ranges = family.ranges(dtype) if ranges is None else ranges
        family = family.structure
    if ranges is None:
        raise ValueError("sample_scenario: a FamilyStructure needs its FamilyRanges")
    r = jax.tree.map(lambda a: jnp.asarray(a, dtype), ranges)
    pos, ang, vel, rate = r.noise_pos, r.noise_ang, r.noise_vel, r.noise_rate
    noise_std = jnp.stack([pos, ang, ang, ang, pos, pos, vel, rate, rate, rate, vel, vel])
    noise_key = jax.random.key_data(jax.random.fold_in(key, _NOISE))
    if family.deterministic:
        return base._replace(noise_std=noise_std, noise_key=noise_key) if family.has_noise else base
    k = lambda tag: jax.random.fold_in(key, tag)  # noqa: E731
    amp, w, phase = _turbulence(k(_TURB), family.n_sines, r, dtype)
    t0, dur, gamp = _gusts(k(_GUST), family.n_gusts, r, dtype)
    kd = jax.random.split(k(_D14), 3)
    dist = Disturbance(
        sin_amp=amp,
        sin_freq=w,
        sin_phase=phase,
        gust_t0=t0,
        gust_dur=dur,
        gust_amp=gamp,
        d14_amp=_u(kd[0], r.d14_amp, (2,), dtype),
        d14_freq=_u(kd[1], r.d14_freq, (2,), dtype),
        d14_phase=_u(kd[2], r.d14_phase, (2,), dtype),
        damping=base.disturbance.damping,
    )
    kv = jax.random.split(k(_VAR), 5)
    var = Variation(
        dm_amp=_u(kv[0], r.dm_amp, (), dtype),
        dI_amp=jnp.concatenate(
            [_u(kv[1], r.dIxy_amp, (2,), dtype), _u(kv[2], r.dIz_amp, (1,), dtype)]
        ),
        freq=_u(kv[3], r.var_freq, (), dtype),
        phase=_u(kv[4], r.var_phase, (), dtype),
    )
    spread = jnp.stack([r.x0_pos, r.x0_ang, r.x0_ang, r.x0_ang, r.x0_pos, r.x0_pos])
    dx = _u(k(_X0), (-1.0, 1.0), (6,), dtype) * spread
    x0 = base.x0.at[:6].add(dx)
    return base._replace(
        variation=var, disturbance=dist, x0=x0, noise_std=noise_std, noise_key=noise_key
    )
