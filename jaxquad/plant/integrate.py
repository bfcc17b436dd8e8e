"""Fixed-step RK4 with zero-order-hold inputs, and an open-loop ``lax.scan`` rollout."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax import Array

from jaxquad.numerics.unrolled import unroll
from jaxquad.plant.reference import reference_increment, reference_state
from jaxquad.plant.scenario import Scenario, plant_rhs, plant_rhs_rows, time_terms

__all__ = ["rk4_increment", "rk4_step", "plant_step", "plant_step_offset", "open_loop"]


def rk4_increment(f: Callable, t: Array, x, dt: Array):
    """``x(t + dt) - x(t)`` of one classical Runge-Kutta step of ``x' = f(t, x)``; ``x`` an
    array or a pytree of arrays (the rows of the closed loop's state) with ``f`` returning
    the same structure."""
    tm = jax.tree.map
    half = t + 0.5 * dt  # one value for both midpoint stages: their time terms are shared
    k1 = f(t, x)
    k2 = f(half, tm(lambda a, k: a + 0.5 * dt * k, x, k1))
    k3 = f(half, tm(lambda a, k: a + 0.5 * dt * k, x, k2))
    k4 = f(t + dt, tm(lambda a, k: a + dt * k, x, k3))
    return tm(lambda a, b, c, d: (dt / 6) * (a + 2 * b + 2 * c + d), k1, k2, k3, k4)


def rk4_step(f: Callable[[Array, Array], Array], t: Array, x: Array, dt: Array) -> Array:
    """One classical Runge-Kutta step of ``x' = f(t, x)`` from t to t + dt."""
    return x + rk4_increment(f, t, x, dt)


def plant_step(sc: Scenario, t: Array, state: Array, u: Array, dt: Array) -> Array:
    """Advance the plant by dt with the input u (4,) held constant over the step (ZOH)."""
    return rk4_step(lambda tt, x: plant_rhs(sc, tt, x, u), t, state, dt)


def plant_step_offset(sc: Scenario, t: Array, offset: Array, u: Array, dt: Array) -> Array:
    """:func:`plant_step` in the shifted frame: ``offset = X - X_ref(t)`` (12,) -> at t + dt.

    The same RK4 step of the same state ``X = X_ref(t) + offset`` (Eq. 6 never reads the
    positions z, x, y, so their rounding in X does not matter), but the new offset is
    ``offset + (dX - dX_ref)``, with the reference increment in closed form (any reference
    kind, :func:`~jaxquad.plant.references.reference_increment`): the offset of a
    float32 run keeps ulps of millimetres, not of the metres travelled (:mod:`jaxquad.sim`).
    The step works on the rows of the state (:func:`~jaxquad.plant.scenario.plant_rhs_rows`)
    and stacks the new offset once (:mod:`jaxquad.numerics.fusion`).
    """
    ref, ref_inc = reference_state(sc.reference, t), reference_increment(sc.reference, t, dt)
    off = unroll(offset, 0)
    X = [ref[i] + off[i] for i in range(12)]
    uu = unroll(u, 0)
    terms = {}  # the time terms of each stage time, once (the midpoint stages share one)

    def f(tt, x):
        if id(tt) not in terms:
            terms[id(tt)] = time_terms(sc, tt)
        return plant_rhs_rows(sc, tt, x, uu, terms[id(tt)])

    inc = rk4_increment(f, t, X, dt)
    return jnp.stack([off[i] + (inc[i] - ref_inc[i]) for i in range(12)])


def open_loop(sc: Scenario, inputs: Array, dt: float, t0: float = 0.0) -> Array:
    """Roll the plant forward under a (T, 4) input sequence; returns states (T + 1, 12).

    The scenario's dtype (``sc.x0.dtype``) governs: inputs, dt and t0 are cast to it, so a
    float64 input sequence cannot promote the ``lax.scan`` carry of a float32 scenario.
    """
    dt = jnp.asarray(dt, sc.x0.dtype)
    t0 = jnp.asarray(t0, sc.x0.dtype)
    inputs = jnp.asarray(inputs, sc.x0.dtype)

    def body(state, ku):
        k, u = ku
        nxt = plant_step(sc, t0 + k * dt, state, u, dt)
        return nxt, nxt

    ks = jnp.arange(inputs.shape[0], dtype=sc.x0.dtype)
    _, traj = jax.lax.scan(body, sc.x0, (ks, inputs))
    return jnp.concatenate([sc.x0[None], traj], axis=0)
