"""Fixed-step RK4 with zero-order-hold inputs, and an open-loop ``lax.scan`` rollout."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax import Array

from jaxquad.scenario import Scenario, plant_rhs

__all__ = ["rk4_step", "plant_step", "open_loop"]


def rk4_step(f: Callable[[Array, Array], Array], t: Array, x: Array, dt: Array) -> Array:
    """One classical Runge-Kutta step of ``x' = f(t, x)`` from t to t + dt."""
    k1 = f(t, x)
    k2 = f(t + 0.5 * dt, x + 0.5 * dt * k1)
    k3 = f(t + 0.5 * dt, x + 0.5 * dt * k2)
    k4 = f(t + dt, x + dt * k3)
    return x + (dt / 6) * (k1 + 2 * k2 + 2 * k3 + k4)


def plant_step(sc: Scenario, t: Array, state: Array, u: Array, dt: Array) -> Array:
    """Advance the plant by dt with the input u (4,) held constant over the step (ZOH)."""
    return rk4_step(lambda tt, x: plant_rhs(sc, tt, x, u), t, state, dt)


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
