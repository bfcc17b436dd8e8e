"""Configuration -> pytrees: the scenario, the fuzzy design and the gains of a validated
:class:`~jaxquad.config.schema.Config` (every default comes from the one source of each:
``control.params`` for Table 2 and the design, ``plant`` for Table 1 and Section 5)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax.numpy as jnp

from jaxquad.config import reference
from jaxquad.control import params
from jaxquad.control.params import CMTCGains, FuzzyDesign, PTCMGains, _sets, default_design
from jaxquad.plant.disturbance import Disturbance, Variation
from jaxquad.plant.dynamics import PlantParams
from jaxquad.plant.scenario import Scenario, cast, paper_scenario

if TYPE_CHECKING:
    from jaxquad.config.schema import Config

__all__ = ["scenario", "design", "ptcm_gains", "cmtc_gains"]


def scenario(cfg: Config) -> Scenario:
    """Section 5 scenario with the configured plant, D(t), variations, reference (any kind,
    :mod:`jaxquad.config.reference`), X(0)."""
    dt, d, r = cfg.dtype, cfg.disturbance, cfg.reference
    a = lambda v: jnp.asarray(v, dt)  # noqa: E731
    base = paper_scenario(dt)
    ref = reference.build(r, dt)
    return base._replace(
        plant=cast(PlantParams(**cfg.plant.model_dump()), dt),
        variation=Variation(a(d.dm_amp), a(d.dI_amp), a(d.variation_freq), a(0.0)),
        disturbance=Disturbance(
            *(a(getattr(d, f)) for f in Disturbance._fields),
        ),
        reference=ref,
        x0=a(reference.initial_state(r, ref)),
    )


def design(cfg: Config, gravity_prior: bool = False) -> FuzzyDesign:
    """The default design with the configured membership scales and command filter."""
    dt, s = cfg.dtype, cfg.design
    base = default_design(dt, PlantParams(**cfg.plant.model_dump()), gravity_prior)
    sets = lambda sc: _sets(sc, dt, s.sigma_lo, s.sigma_hi)  # noqa: E731
    return base._replace(
        edot=sets(s.edot_scale),
        edot_range=2 * jnp.asarray(s.edot_scale, dt),
        att=sets(s.att_scale),
        att_range=2 * jnp.asarray(s.att_scale, dt),
        s=sets(s.s_scale),
        s_range=2 * jnp.asarray(s.s_scale, dt),
        filter_omega=jnp.asarray(s.filter_omega, dt),
        filter_zeta=jnp.asarray(s.filter_zeta, dt),
    )


def ptcm_gains(cfg: Config) -> PTCMGains:
    """Table 2 PTCM gains with the configured overrides; vartheta defaults to N / 10."""
    p, dt = cfg.ptcm, cfg.dtype
    N = jnp.asarray(p.N, dt)
    vt = jnp.asarray(p.vartheta, dt) if p.vartheta is not None else 0.1 * N  # as ptcm_gains
    return params.ptcm_gains(dt)._replace(
        **{f: jnp.asarray(getattr(p, f), dt) for f in PTCMGains._fields if f != "vartheta"},
        vartheta=vt,
    )


def cmtc_gains(cfg: Config) -> CMTCGains:
    """Table 2 CMTC gains with the configured overrides."""
    c, dt = cfg.cmtc, cfg.dtype
    return params.cmtc_gains(dt)._replace(
        **{f: jnp.asarray(getattr(c, f), dt) for f in CMTCGains._fields}
    )
