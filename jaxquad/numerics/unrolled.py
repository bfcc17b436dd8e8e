"""Reductions over short, static axes written as elementwise chains.

In the lanes layout (:mod:`jaxquad.sim`) the reduced axes are short leading ones (3 to 12
entries) and the lanes are innermost. XLA:CPU sends ``reduce`` to a library kernel that is
slow on such shapes (about 0.3 us per env-step for the 18 reaching-law sums of PTCM alone);
``a[0] + a[1] + ...`` is plain elementwise work that fuses with its producers. Same values up
to the summation order (left to right here).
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


def _summed_axes(in_shape: tuple[int, ...], shape: tuple[int, ...]) -> tuple[int, ...]:
    lead = len(shape) - len(in_shape)
    return tuple(i for i, m in enumerate(shape) if i < lead or (in_shape[i - lead] == 1 != m))


@functools.partial(jax.custom_vjp, nondiff_argnums=(1,))
def broadcast_unrolled(a: Array, shape: tuple[int, ...]) -> Array:
    """``jnp.broadcast_to(a, shape)``, whose cotangent sums the broadcast axes as chains of
    adds (:func:`axis_sum`, for axes up to :data:`MAX_COPIES` long) where a broadcast's
    transpose is a ``reduce`` over a short leading axis, which XLA:CPU leaves scalar inside
    a fusion. The forward pass is the broadcast itself (reverse mode only: no ``jvp``)."""
    return jnp.broadcast_to(a, shape)


def _bcast_fwd(a, shape):
    return jnp.broadcast_to(a, shape), jnp.shape(a)


def _bcast_bwd(shape, in_shape, ct):
    for ax in reversed(_summed_axes(in_shape, shape)):
        ct = axis_sum(ct, ax) if ct.shape[ax] <= MAX_COPIES else jnp.sum(ct, ax)
    return (jnp.reshape(ct, in_shape),)


broadcast_unrolled.defvjp(_bcast_fwd, _bcast_bwd)
