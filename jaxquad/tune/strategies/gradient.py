"""The optax loop: one iterate, ``value_and_grad`` of the augmented Lagrangian
(:func:`~jaxquad.tune.objective.lagrangian`) through the closed loop on each generation's
draws, ``chain(clip_by_global_norm, <optimizer>)``, projection onto the box; after each
step the multipliers of the constrained inputs by dual ascent, ``lam <- max(0, lam + eta
g)`` (the method of multipliers, with a dual step ``eta`` below the penalty ``mu``: a dual
step of ``mu`` after every single primal step oscillates, see tests/test_tune.py). A
non-finite gradient skips the step."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxquad.tune.strategies.base import Ask, Told

__all__ = ["Gradient"]

_OPT = {"adam": optax.adam, "sgd": optax.sgd, "adabelief": optax.adabelief, "nadam": optax.nadam}


class Gradient:
    name = "gradient"
    popsize = 1  # one iterate

    def __init__(self, theta0, lo, hi, optimizer, learning_rate, clip_norm, penalty, dual_step):
        self.theta0, self.lo, self.hi = np.asarray(theta0), np.asarray(lo), np.asarray(hi)
        self.mu, self.eta = float(penalty), float(dual_step)
        self.tx = optax.chain(optax.clip_by_global_norm(clip_norm), _OPT[optimizer](learning_rate))

    def init(self, x0=None):
        x = self.theta0.copy() if x0 is None else np.asarray(x0, np.float64)
        opt = jax.tree.map(np.asarray, self.tx.init(x))
        return {"theta": x, "opt": opt, "lam": np.zeros(4), "skipped": 0}

    def ask(self, state, progress: float) -> Ask:
        return Ask(state["theta"][None], grad=True, lam=state["lam"], mu=self.mu)

    def tell(self, state, ask: Ask, told: Told):
        if not np.all(np.isfinite(told.grad)):
            return dict(state, skipped=state["skipped"] + 1)
        grad = jnp.asarray(told.grad)  # JAX's dtype: optax casts to its leaves' dtype
        upd, opt = self.tx.update(grad, state["opt"], state["theta"])
        theta = np.clip(np.asarray(optax.apply_updates(state["theta"], upd)), self.lo, self.hi)
        lam = np.maximum(0.0, state["lam"] + self.eta * np.nan_to_num(told.g))
        opt = jax.tree.map(np.asarray, opt)  # host arrays: the checkpoint pickles them
        return dict(state, theta=np.asarray(theta, np.float64), opt=opt, lam=lam)

    def favourite(self, state) -> np.ndarray:
        return state["theta"]

    def describe(self, state) -> dict:
        return {"lam_max": float(np.max(state["lam"]))}
