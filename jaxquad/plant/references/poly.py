"""Piecewise polynomials in Taylor form: the segment of a time, derivatives, exact increments.

A piecewise polynomial of degree D with K segments is ``knots`` (K, *lanes), the start time
of each segment in ascending order, and ``coef`` (A, K, D + 1, *lanes), per axis and segment
the Taylor coefficients at the segment's start: ``coef[a, k, j] = p_a^(j)(knots[k])``, so

    p_a(t) = sum_j coef[a, k, j] (t - knots[k])^j / j!   for knots[k] <= t < knots[k + 1].

Segment 0 also holds before ``knots[1]``, the last one after its start. Padding segments
have ``knots = +inf`` and are never selected. Lanes (:mod:`jaxquad.sim.lanes`): only the
leading axes are indexed; a lane's segment is looked up in its own knots.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax import Array

from jaxquad.numerics.unrolled import unroll

__all__ = ["segment", "take", "derivatives", "increment", "LINEAR_SEARCH_MAX"]

#: up to this many segments the lookup counts the knots at or before t (elementwise work that
#: fuses); above it, a branch-free bisection of ceil(log2 K) one-element gathers
LINEAR_SEARCH_MAX = 32


def segment(knots: Array, t: Array) -> Array:
    """The index of the segment that holds ``t``: the largest ``k`` with ``knots[k] <= t``,
    0 before ``knots[1]`` (int32, the broadcast shape of ``t`` and a lane of ``knots``)."""
    n = knots.shape[0]
    shape = jnp.broadcast_shapes(jnp.shape(t), knots.shape[1:])
    if n == 1:
        return jnp.zeros(shape, jnp.int32)
    if n <= LINEAR_SEARCH_MAX:
        at_or_before = [(t >= k).astype(jnp.int32) for k in unroll(knots, 0)[1:]]
        return jnp.broadcast_to(functools.reduce(jnp.add, at_or_before), shape)
    idx = jnp.zeros(shape, jnp.int32)
    step = 1 << (n - 1).bit_length() - 1
    while step:  # invariant: knots[idx] <= t, or idx = 0
        cand = jnp.minimum(idx + step, n - 1)
        idx = jnp.where((idx + step <= n - 1) & (take(knots, cand, 0) <= t), cand, idx)
        step >>= 1
    return idx


def take(a: Array, idx: Array, axis: int) -> Array:
    """``a`` at index ``idx`` (per lane) along the leading ``axis``, that axis removed."""
    n = a.shape[axis]
    if n == 1:
        return jax.lax.index_in_dim(a, 0, axis, keepdims=False)
    lanes = idx.shape
    lead = a.ndim - len(lanes)  # the axes before the lanes
    if n <= LINEAR_SEARCH_MAX:  # a chain of selects: elementwise work that fuses
        rows = unroll(a, axis)
        out = rows[0]
        for k in range(1, n):
            out = jnp.where(idx == k, rows[k], out)
        return out
    shape = [1] * lead + list(lanes)
    got = jnp.take_along_axis(a, idx.reshape(shape), axis, mode="clip")
    return jax.lax.index_in_dim(got, 0, axis, keepdims=False)


def derivatives(c: list[Array], tau: Array) -> list[Array]:
    """``[p(s + tau), p'(s + tau), ..., p^(D)(s + tau)]`` of the Taylor coefficients ``c``
    (``D + 1`` arrays, ``c[j] = p^(j)(s)``), each by Horner's rule in ``tau``."""
    d = len(c) - 1
    out = []
    for m in range(d + 1):
        r = c[d]
        for j in range(d - 1, m - 1, -1):
            r = c[j] + r * tau * (1.0 / (j - m + 1))
        out.append(r)
    return out


def increment(d: list[Array], h: Array) -> tuple[Array, Array]:
    """``p(s + h) - p(s)`` and ``p'(s + h) - p'(s)`` from the derivatives ``d`` at ``s``
    (``d[m] = p^(m)(s)``): the Taylor sums ``sum_{m>=1} d[m] h^m / m!`` and
    ``sum_{m>=2} d[m] h^(m-1) / (m-1)!``, exact for a polynomial and free of the
    cancellation of ``p(s + h) - p(s)`` (accurate to ulps of the increment, not of p)."""
    zero = jnp.zeros_like(d[0] * h)
    n = len(d) - 1
    if n == 0:
        return zero, zero
    dp = d[n]
    for m in range(n - 1, 0, -1):
        dp = d[m] + dp * h * (1.0 / (m + 1))
    dv = zero
    if n >= 2:
        dv = d[n]
        for m in range(n - 1, 1, -1):
            dv = d[m] + dv * h * (1.0 / m)
    return dp * h, dv * h
