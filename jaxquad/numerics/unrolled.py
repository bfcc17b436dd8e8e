"""Reductions over short, static axes written as elementwise chains.

In the lanes layout (:mod:`jaxquad.sim`) the reduced axes are short leading ones (3 to 12
entries) and the lanes are innermost. XLA:CPU sends ``reduce`` to a library kernel that is
slow on such shapes (about 0.3 us per env-step for the 18 reaching-law sums of PTCM alone);
``a[0] + a[1] + ...`` is plain elementwise work that fuses with its producers. Same values up
to the summation order (left to right here). The same holds for the backward pass, where a
broadcast's transpose is such a reduce: :func:`broadcast_unrolled` sums it as a chain.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax import Array

__all__ = ["unroll", "axis_sum", "axis_all", "broadcast_unrolled"]


def unroll(a: Array, axis: int) -> list[Array]:
    """The slices of ``a`` along ``axis`` (static length), as a list.

    One ``lax.split``, not n slices: the same slices forward, but its transpose is one
    concatenate of the n cotangents, where a slice's is a pad to the whole array (n pads and
    n - 1 adds of the whole array per unrolled axis in the backward pass)."""
    axis = axis % a.ndim
    parts = jax.lax.split(a, [1] * a.shape[axis], axis)
    return [jax.lax.squeeze(p, (axis,)) for p in parts]


def axis_sum(a: Array, axis: int) -> Array:
    """``jnp.sum(a, axis)`` as a left-to-right chain of adds (zeros if the axis is empty)."""
    if a.shape[axis] == 0:
        return jnp.sum(a, axis)
    return functools.reduce(jnp.add, unroll(a, axis))


def axis_all(a: Array, axis: int) -> Array:
    """``jnp.all(a, axis)`` as a chain of logical ands (true if the axis is empty)."""
    if a.shape[axis] == 0:
        return jnp.all(a, axis)
    return functools.reduce(jnp.logical_and, unroll(a, axis))


#: the longest axis :func:`broadcast_unrolled` sums along as a chain (longer ones: a reduce)
MAX_COPIES = 16


def _copies(a: Array, shape: tuple[int, ...]) -> Array:
    """``jnp.broadcast_to(a, shape)`` as concatenated copies along the axes of up to
    :data:`MAX_COPIES` entries: its transpose sums the copies as a chain of adds."""
    a = jnp.reshape(a, (1,) * (len(shape) - a.ndim) + a.shape)
    for ax, (n, m) in enumerate(zip(a.shape, shape, strict=True)):
        if n == 1 and 1 < m <= MAX_COPIES:
            a = jnp.concatenate([a] * m, axis=ax)
    return jnp.broadcast_to(a, shape)


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def broadcast_unrolled(a: Array, shape: tuple[int, ...]) -> Array:
    """``jnp.broadcast_to(a, shape)`` whose tangent is built from copies (:func:`_copies`),
    so that reverse mode sums the cotangent as a chain of adds: a broadcast's transpose is a
    ``reduce`` over a short leading axis, which XLA:CPU leaves scalar inside a fusion. The
    value is the broadcast itself; forward and reverse mode both work."""
    return jnp.broadcast_to(a, shape)


@broadcast_unrolled.defjvp
def _broadcast_unrolled_jvp(shape, primals, tangents):
    (a,), (t,) = primals, tangents
    return jnp.broadcast_to(a, shape), _copies(t, shape)
