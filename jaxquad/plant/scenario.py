"""The closed-loop scenario as one pytree: plant, variations, disturbances, reference, X(0)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from jaxquad.numerics.fusion import materialize
from jaxquad.numerics.unrolled import unroll
from jaxquad.plant.disturbance import (
    Disturbance,
    Variation,
    default_disturbance,
    default_variation,
    disturbance_rows,
    true_params,
)
from jaxquad.plant.disturbance import time_terms as disturbance_time_terms
from jaxquad.plant.dynamics import PlantParams, acceleration_rows
from jaxquad.plant.reference import Reference, default_reference, initial_state

__all__ = ["Scenario", "paper_scenario", "plant_rhs", "plant_rhs_rows", "time_terms", "cast"]


class Scenario(NamedTuple):
    """Everything the plant side of a rollout needs; every leaf is a traced array."""

    plant: PlantParams  # nominal Table 1 values
    variation: Variation  # time-varying mass / inertia
    disturbance: Disturbance  # d1..d6
    reference: Reference  # any kind (:mod:`jaxquad.plant.references`); default the helix
    x0: Array  # (12,) initial state
    noise_std: Array  # (12,) std of additive Gaussian measurement noise on the state
    noise_key: Array  # (2,) uint32 raw PRNG key of the noise (used if SimConfig.noise)


def cast(tree, dtype):
    """Cast every floating leaf of a pytree to ``dtype`` (integer and bool leaves are kept)."""

    def one(a):
        a = jnp.asarray(a)
        return a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a

    return jax.tree.map(one, tree)


def paper_scenario(dtype=jnp.float32) -> Scenario:
    """Section 5 of the paper, with the README's default D(t)."""
    return Scenario(
        plant=cast(PlantParams(), dtype),
        variation=default_variation(dtype),
        disturbance=default_disturbance(dtype),
        reference=default_reference(dtype),
        x0=initial_state(dtype),
        noise_std=jnp.zeros(12, dtype),
        noise_key=jax.random.key_data(jax.random.key(0)),
    )


def plant_rhs(sc: Scenario, t: Array, state: Array, u: Array) -> Array:
    """True closed-form dynamics at time t (Eq. 6 with p(t) and d(t, state)); (12,)."""
    return jnp.stack(plant_rhs_rows(sc, t, unroll(state, 0), unroll(u, 0)))


def plant_rhs_rows(sc: Scenario, t: Array, x: list, u: list, terms=None) -> list:
    """:func:`plant_rhs` on rows (lists of the 12 state and 4 input entries, each of the lane
    shape): ``[X', X'']`` as a list. The accelerations are stored once each, so that an RK4
    stage is computed once however many later expressions read it
    (:mod:`jaxquad.numerics.fusion`). ``terms``: :func:`time_terms` of ``t`` if already
    computed."""
    p, d_terms = time_terms(sc, t) if terms is None else terms
    d = disturbance_rows(sc.disturbance, t, x[1:4], d_terms)
    return list(x[6:12]) + [materialize(a) for a in acceleration_rows(p, x, u, d)]


def time_terms(sc: Scenario, t: Array):
    """What Eq. 6 needs of t alone: the true parameters p(t) and the disturbances' time terms
    (:func:`~jaxquad.plant.disturbance.time_terms`)."""
    return true_params(sc.plant, sc.variation, t), disturbance_time_terms(sc.disturbance, t)
