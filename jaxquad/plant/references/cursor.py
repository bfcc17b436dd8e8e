"""Where a rollout is in a piecewise reference, carried from step to step instead of searched.

A batch whose runs each fly their own piecewise mission (a reference family, per-run
scenarios) reads per-lane segment tables of K x 4 x (D + 1) floats: searched and looked
up twice a step (the segment of t and of t + dt), those reads were most of the cost of a
mission per run (docs/performance.md). The rollout instead carries a :class:`Cursor`,
the segment i of the current time and the one after it, and evaluates the reference
through its :class:`CursorView`: no search and no lookup, the arithmetic of
:func:`~jaxquad.plant.references.general.reference` and
:func:`~jaxquad.plant.references.general.reference_increment` on the same coefficients
(tested bit for bit against the search). :func:`advance` moves a lane on when the next
step's time reaches its next knot, and looks up the segment after that only at steps
where some lane moves on.

A step may cross at most one knot (every segment at least ``dt`` long, as the
configuration checks); the view takes a second crossing for the first, as the search
takes segment i for the segments in between.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from jaxquad.numerics.fusion import materialize
from jaxquad.numerics.unrolled import unroll
from jaxquad.plant.references import general, poly
from jaxquad.plant.references.general import PolyHarmonicReference

__all__ = ["Cursor", "CursorView", "init", "view", "advance", "reference", "reference_increment"]


class Cursor(NamedTuple):
    """``index`` (*lanes) int32, the segment i of the current time; ``knots`` (2, *lanes)
    the starts of segments i and i + 1 (+inf after the last); ``coef`` (4, 2, D + 1, *lanes)
    their Taylor coefficients."""

    index: Array
    knots: Array
    coef: Array


class CursorView(NamedTuple):
    """A reference seen from its cursor: segments i and i + 1 (``knots``, ``coef`` as in
    :class:`Cursor`) and the reference's harmonics."""

    knots: Array
    coef: Array
    omega: Array
    cos_amp: Array
    sin_amp: Array


def _lookup(ref: PolyHarmonicReference, k: Array) -> tuple[Array, Array]:
    """Start (+inf past the last segment) and coefficients (4, D + 1, *lanes) of segment k."""
    n = ref.knots.shape[0]
    kc = jnp.minimum(k, n - 1)
    start = jnp.where(k < n, poly.take(ref.knots, kc, 0), jnp.inf)
    return start, poly.take(ref.coef, kc, 1)


def init(ref: PolyHarmonicReference, t: Array) -> Cursor:
    """The cursor at time ``t`` (one search, two lookups)."""
    k = poly.segment(ref.knots, jnp.asarray(t, ref.coef.dtype))
    (s0, c0), (s1, c1) = _lookup(ref, k), _lookup(ref, k + 1)
    return Cursor(k, jnp.stack([s0, s1]), jnp.stack([c0, c1], axis=1))


def view(ref: PolyHarmonicReference, cur: Cursor) -> CursorView:
    return CursorView(cur.knots, cur.coef, ref.omega, ref.cos_amp, ref.sin_amp)


def advance(ref: PolyHarmonicReference, cur: Cursor, t: Array) -> Cursor:
    """The cursor at the next step's time ``t`` (computed as that step computes it): a lane
    whose next segment starts at or before ``t`` moves on one segment. The segment after
    the new one is looked up in a ``lax.cond`` taken only when some lane moves on; every
    lane's values are the same either way, so no result depends on the batch."""
    adv = t >= cur.knots[1]
    nxt = jax.lax.cond(
        jnp.any(adv),
        lambda: _lookup(ref, cur.index + 2),
        lambda: (cur.knots[1], cur.coef[:, 1]),
    )
    knots = jnp.stack([jnp.where(adv, cur.knots[1], cur.knots[0]),
                       jnp.where(adv, nxt[0], cur.knots[1])])  # fmt: skip
    coef = jnp.stack([jnp.where(adv, cur.coef[:, 1], cur.coef[:, 0]),
                      jnp.where(adv, nxt[1], cur.coef[:, 1])], axis=1)  # fmt: skip
    return Cursor(cur.index + adv.astype(jnp.int32), knots, coef)


def _derivatives(v: CursorView, t: Array) -> list[Array]:
    """Segment i's derivatives at t, stored (as the search's ``general._at``)."""
    return [materialize(d) for d in poly.derivatives(unroll(v.coef[:, 0], 1), t - v.knots[0])]


def reference(v: CursorView, t: Array) -> tuple[Array, Array, Array]:
    """:func:`~jaxquad.plant.references.general.reference` of the viewed reference."""
    t = jnp.asarray(t, v.coef.dtype)
    return general.values(v, t, _derivatives(v, t))


def reference_increment(v: CursorView, t: Array, dt: Array) -> Array:
    """:func:`~jaxquad.plant.references.general.reference_increment` of the viewed
    reference: split at segment i + 1's start when ``t + dt`` reaches it."""
    t = jnp.asarray(t, v.coef.dtype)
    kj = v.knots[1]
    dp, dv = general.split_increment(
        _derivatives(v, t), unroll(v.coef[:, 1], 1), t + dt >= kj, kj, t, dt
    )
    return general.finish_increment(v, t, dt, dp, dv)
