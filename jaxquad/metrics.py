"""Tracking metrics accumulated inside the rollout scan (memory-lean: O(1) in the horizon).

Per window ``[t0, t1)`` (static): per-axis integral of squared error, max |error| and sample
count; per-input total variation (chattering index = TV / window duration) and integral of
u^2 (control effort); the number of steps where the Eq. 10 arcsin saturated.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

__all__ = ["MetricsAcc", "metrics_init", "metrics_update", "metrics_finalize"]


class MetricsAcc(NamedTuple):
    sq: Array  # (W, 6) sum of e^2
    max_abs: Array  # (W, 6)
    count: Array  # (W,)
    tv: Array  # (W, 4) sum |u_k - u_{k-1}|
    effort: Array  # (W, 4) sum u^2 dt
    sat: Array  # (W,) saturated steps


def metrics_init(n_windows: int, dtype, lanes: tuple[int, ...] = ()) -> MetricsAcc:
    z = lambda *s: jnp.zeros((*s, *lanes), dtype)  # noqa: E731
    return MetricsAcc(
        z(n_windows, 6),
        z(n_windows, 6),
        z(n_windows),
        z(n_windows, 4),
        z(n_windows, 4),
        z(n_windows),
    )


def metrics_update(
    acc: MetricsAcc,
    windows: Array,
    t: Array,
    e: Array,
    u: Array,
    u_prev: Array,
    sat: Array,
    live: Array,
    dt: Array,
) -> MetricsAcc:
    """Add one step at time t; ``windows`` (W, 2); steps with ``live`` false add nothing."""
    inside = (t >= windows[:, 0]) & (t < windows[:, 1]) & live
    prev_inside = inside & (t - dt >= windows[:, 0])
    m = inside.astype(e.dtype)[:, None]
    ea = jnp.abs(e)[None, :]
    return MetricsAcc(
        sq=acc.sq + m * jnp.square(e)[None, :],
        max_abs=jnp.where(inside[:, None], jnp.maximum(acc.max_abs, ea), acc.max_abs),
        count=acc.count + inside.astype(e.dtype),
        tv=acc.tv + prev_inside.astype(e.dtype)[:, None] * jnp.abs(u - u_prev)[None, :],
        effort=acc.effort + m * jnp.square(u)[None, :] * dt,
        sat=acc.sat + (inside & sat).astype(e.dtype),
    )


def metrics_finalize(acc: MetricsAcc, windows: Array, dt: Array) -> dict[str, Array]:
    """RMS / max-abs error per axis, chattering index and effort per input, per window."""
    n = jnp.maximum(acc.count, 1.0)
    dur = jnp.maximum(acc.count * dt, dt)
    return dict(
        rmse=jnp.sqrt(acc.sq / n[:, None]),
        max_abs=acc.max_abs,
        chattering=acc.tv / dur[:, None],
        effort=acc.effort,
        saturated_steps=acc.sat,
        samples=acc.count,
    )
