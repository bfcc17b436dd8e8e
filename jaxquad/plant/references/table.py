"""A reference shared by every lane, evaluated for all steps before the rollout and read
back one row per step.

A shared reference (one mission for the whole batch: the engine's Monte Carlo, a sweep
over gains) does not depend on the state, so its X_d, X_d', X_d'' and increment at every
step time can be computed before the scan, vectorised over the steps, and the scan body
reads one row (:func:`at`, a dynamic slice of a table that is a scan constant). Inside the
step that leaves a load where the general reference's chain of segment search, lookups,
polynomial and harmonic sums was, and XLA:CPU, which copies cheap producers into every
consumer (:mod:`jaxquad.numerics.fusion`), copies the load. The values are those of
:func:`~jaxquad.plant.references.general.reference` and
:func:`~jaxquad.plant.references.general.reference_increment` at the step times
``k * dt`` as the step computes them (tested against the direct evaluation).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from jaxquad.numerics.fusion import materialize
from jaxquad.plant.references import general

__all__ = ["TableView", "tabulate", "at", "reference", "reference_increment"]


class TableView(NamedTuple):
    """X_d, X_d', X_d'' (6, *lanes) and the increment X_ref(t + dt) - X_ref(t) (12, *lanes)
    at one step time; :func:`tabulate` gives them with a leading step axis."""

    pos: Array
    vel: Array
    acc: Array
    inc: Array


def tabulate(ref: general.PolyHarmonicReference, n_steps: int, dt: Array) -> TableView:
    """The general reference ``ref`` at the step times ``k * dt``, k = 0 .. n_steps - 1
    (computed as the rollout's step computes its time), with a leading step axis."""
    dtype = dt.dtype
    ts = materialize(jnp.arange(n_steps).astype(dtype) * dt)

    def row(t):
        pos, vel, acc = general.reference(ref, t)
        return TableView(pos, vel, acc, general.reference_increment(ref, t, dt))

    return jax.vmap(row)(ts)


def at(table: TableView, k: Array) -> TableView:
    """Row ``k`` of a table."""
    return jax.tree.map(lambda a: jax.lax.dynamic_index_in_dim(a, k, 0, keepdims=False), table)


def reference(v: TableView, t: Array) -> tuple[Array, Array, Array]:
    """X_d, X_d', X_d'' of the row (``t`` is the row's time)."""
    return v.pos, v.vel, v.acc


def reference_increment(v: TableView, t: Array, dt: Array) -> Array:
    """The increment of the row (``t``, ``dt`` are the row's)."""
    return v.inc
