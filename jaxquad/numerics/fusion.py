"""Where XLA:CPU stores an intermediate instead of recomputing it.

XLA:CPU has no multi-output fusion: every fusion writes one array, and a cheap elementwise
producer with several consumers is copied into each of them. In the closed-loop step that
turns shared intermediates (the sines and cosines of the attitude, the time-varying plant
parameters, the disturbances, a Runge-Kutta stage) into work done once per consumer, and
their consumers into long loops that LLVM leaves scalar (measured: Eq. 6's RK4 step took
1190 ns per env-step as generated from the stacked form, 157 ns with its stage derivatives
and time terms stored). XLA never copies a division into its consumers, so
:func:`materialize` divides by an exact runtime one: the value is computed once, written
to memory and read by every consumer; ``x / 1`` is ``x`` bit for bit (infinities and NaN
included) and its derivative is exactly 1.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

__all__ = ["materialize", "materialize_mask"]


def materialize(x: Array) -> Array:
    """``x``, computed once and stored (a fusion boundary XLA:CPU keeps); exact.

    The divisor ``max(sign(|x|), 1)`` is 1 for every ``x`` (NaN stays NaN) but is not a
    constant XLA can fold, so the division survives optimisation.
    """
    one = jnp.maximum(jnp.sign(jnp.abs(jax.lax.stop_gradient(x))), jnp.ones((), x.dtype))
    return x / one


def materialize_mask(p: Array) -> Array:
    """The boolean ``p``, computed once and stored (:func:`materialize` of it as 0/1 in
    float32, compared back): the backward pass of a checkpointed step reads a mask in every
    cotangent's ``where``, and XLA:CPU otherwise recomputes its whole ``and`` chain inside
    each of those fusions. Exact."""
    return materialize(p.astype(jnp.float32)) > 0.5
