"""Reference trajectories X_d(t) with analytic X_d', X_d'' and accurate increments.

Two pytree types: the paper's :class:`HelixReference` (Section 5, the default) and the
general :class:`PolyHarmonicReference` (per axis a piecewise polynomial plus harmonics) that
the other kinds build: :func:`hover`, :func:`steps` (set-points with minimum-jerk blends),
:func:`circle` (circle / helix with yaw rate), :func:`lemniscate` (Gerono's figure-eight),
:func:`waypoints` (minimum-jerk or -snap through waypoints), :func:`sampled` (a C2 spline
through samples, :func:`read_samples` from a CSV or NPZ file). Seeded missions:
:class:`ReferenceFamily` (:func:`reference_family`, one draw by :func:`draw`; a scenario
whose reference is a family draws it per seed, :func:`jaxquad.plant.family.sample_scenario`).

:func:`reference`, :func:`reference_state` and :func:`reference_increment` dispatch on the
pytree type (static, at trace time), so the plant step and the controllers take either.
Every number is a traced leaf; only the shapes are static. The phi, theta entries of X_d
are zero (Eq. 10 produces them inside the controller).
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from jaxquad.plant.references import cursor, general, helix, table
from jaxquad.plant.references.family import ReferenceFamily, draw, reference_family
from jaxquad.plant.references.fit import read_samples, sampled, waypoints
from jaxquad.plant.references.general import AXES, PolyHarmonicReference, pad, stack
from jaxquad.plant.references.helix import HelixReference, default_reference
from jaxquad.plant.references.kinds import as_general, circle, hover, lemniscate, steps

__all__ = [
    "AXES",
    "HelixReference",
    "PolyHarmonicReference",
    "Reference",
    "ReferenceFamily",
    "circle",
    "default_reference",
    "draw",
    "hover",
    "lemniscate",
    "pad",
    "read_samples",
    "reference",
    "reference_family",
    "reference_increment",
    "reference_state",
    "START_OFFSET",
    "as_general",
    "sampled",
    "stack",
    "start_state",
    "steps",
    "waypoints",
]

#: a reference of any kind
Reference = HelixReference | PolyHarmonicReference

#: Section 5's X(0) - X_d(0) in the positions (Eq. 8 order [z, phi, theta, psi, x, y]):
#: the default start of every kind but the helix, relative to its X_d(0)
START_OFFSET = (-0.1, 0.0, 0.0, 0.2, -0.2, 0.2)


def _impl(ref):
    if isinstance(ref, HelixReference):
        return helix
    if isinstance(ref, PolyHarmonicReference):
        return general
    if isinstance(ref, cursor.CursorView):
        return cursor
    if isinstance(ref, table.TableView):
        return table
    if isinstance(ref, ReferenceFamily):
        raise TypeError(
            "a ReferenceFamily is a distribution of references: draw one first "
            "(references.draw(family, key), or jaxquad.plant.sample_scenario / jaxquad.evaluate, "
            "which draw one per seed)"
        )
    raise TypeError(f"not a reference pytree: {type(ref).__name__}")


def reference(ref: Reference, t: Array) -> tuple[Array, Array, Array]:
    """Desired X_d, X_d', X_d'' (each (6,), Eq. 8 order [z, phi, theta, psi, x, y]) at time
    t, analytic derivatives; phi, theta entries zero."""
    return _impl(ref).reference(ref, t)


def reference_state(ref: Reference, t: Array) -> Array:
    """``X_ref(t) = [X_d, X_d']`` (12,) (phi, theta entries zero)."""
    pos, vel, _ = reference(ref, t)
    return jnp.concatenate([pos, vel])


def reference_increment(ref: Reference, t: Array, dt: Array) -> Array:
    """``X_ref(t + dt) - X_ref(t)`` (12,), computed without cancellation: accurate to a few
    ulps of the increment, not of the position (the rollout's shifted frame relies on it,
    :mod:`jaxquad.sim.closed_loop`)."""
    return _impl(ref).reference_increment(ref, t, dt)


def start_state(ref: Reference, offset=START_OFFSET) -> Array:
    """An X(0) (12,) for ``ref``: ``X_d(0) + offset`` in the positions and the reference's
    rates X_d'(0) (a flying start; the helix's Section 5 X(0) starts at rest instead, and
    from rest a figure-eight entered at speed, away from the offset, threw Table 2's PTCM
    out of its envelope within 1.5 s). Unbatched ``ref``; its dtype."""
    pos, vel, _ = reference(ref, 0.0)
    return jnp.concatenate([pos + jnp.asarray(offset, pos.dtype), vel])
