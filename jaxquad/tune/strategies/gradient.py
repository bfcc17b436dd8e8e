"""The optax loop: one iterate, ``value_and_grad`` of the augmented Lagrangian
(:func:`~jaxquad.tune.objective.lagrangian`) through the closed loop on each generation's
draws, ``chain(clip_by_global_norm, <optimizer>)``, projection onto the box; after each
step the multipliers of the constrained inputs by dual ascent, ``lam <- max(0, lam + eta
g)`` (the method of multipliers, with a dual step ``eta`` below the penalty ``mu``: a dual
step of ``mu`` after every single primal step oscillates, see tests/test_tune.py). A
non-finite gradient skips the step.

With ``line`` (step multipliers, e.g. ``(0, 0.5, 1, 2)``) each generation asks, instead of
the one iterate, the candidates ``clip(theta + a u)`` for every ``a`` in ``line``, ``u`` the
last optax update, and moves to the best of them on the generation's training draws,
feasibility first (:func:`~jaxquad.tune.objective.rank_key`: the long and replayed
stressed draws included), so a step that breaks a constraint there is not taken (``a =
0`` keeps the iterate). The gradient is taken at the iterate the candidates start from,
so the update a generation tries was computed one generation earlier."""

from __future__ import annotations

import jax
import numpy as np
import optax

from jaxquad.tune.objective import rank_key
from jaxquad.tune.strategies.base import Ask, Told

__all__ = ["Gradient"]

_OPT = {"adam": optax.adam, "sgd": optax.sgd, "adabelief": optax.adabelief, "nadam": optax.nadam}


class Gradient:
    name = "gradient"

    def __init__(
        self, theta0, lo, hi, optimizer, learning_rate, clip_norm, penalty, dual_step, line=()
    ):
        self.theta0, self.lo, self.hi = np.asarray(theta0), np.asarray(lo), np.asarray(hi)
        self.mu, self.eta = float(penalty), float(dual_step)
        self.tx = optax.chain(optax.clip_by_global_norm(clip_norm), _OPT[optimizer](learning_rate))
        self.line = tuple(float(a) for a in line)
        self.popsize = max(1, len(self.line))  # one iterate, or its candidates

    def init(self, x0=None):
        x = self.theta0.copy() if x0 is None else np.asarray(x0, np.float64)
        opt = jax.tree.map(np.asarray, self.tx.init(x))
        state = {"theta": x, "opt": opt, "lam": np.zeros(4), "skipped": 0}
        if self.line:
            state.update(update=np.zeros_like(x), step=0.0)
        return state

    def ask(self, state, progress: float) -> Ask:
        theta, lam = state["theta"], state["lam"]
        if not self.line:
            return Ask(theta[None], grad=True, lam=lam, mu=self.mu)
        cand = np.clip(theta + np.asarray(self.line)[:, None] * state["update"], self.lo, self.hi)
        return Ask(cand, grad=True, lam=lam, mu=self.mu, at=theta)

    def tell(self, state, ask: Ask, told: Told):
        if self.line:  # the best candidate on this generation's draws, feasibility first
            k = int(np.argmin(rank_key(told.assessment)))
            state = dict(state, theta=np.asarray(ask.thetas[k], np.float64), step=self.line[k])
        if not np.all(np.isfinite(told.grad)):
            return dict(state, skipped=state["skipped"] + 1)
        at = state["theta"] if ask.at is None or not self.line else np.asarray(ask.at)
        upd, opt = self.tx.update(told.grad, state["opt"], at)
        lam = np.maximum(0.0, state["lam"] + self.eta * np.nan_to_num(told.g))
        opt = jax.tree.map(np.asarray, opt)  # host arrays: the checkpoint pickles them
        if self.line:  # the next candidates start where this generation moved to
            return dict(state, update=np.asarray(upd, np.float64), opt=opt, lam=lam)
        theta = np.clip(np.asarray(optax.apply_updates(state["theta"], upd)), self.lo, self.hi)
        return dict(state, theta=np.asarray(theta, np.float64), opt=opt, lam=lam)

    def favourite(self, state) -> np.ndarray:
        return state["theta"]

    def describe(self, state) -> dict:
        out = {"lam_max": float(np.max(state["lam"]))}
        if self.line:
            out["step"] = float(state["step"])
        return out
