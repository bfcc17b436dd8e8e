"""CMA-ES for the basin, then the gradient loop from CMA-ES's mean: the switch comes when
``switch`` of the budget is spent (the generation it happened at is in the state, so a
resumed run keeps it)."""

from __future__ import annotations

import numpy as np

from jaxquad.tune.objective import rank_key
from jaxquad.tune.strategies.base import Ask, Told

__all__ = ["Hybrid"]


class Hybrid:
    name = "hybrid"

    def __init__(self, cma, grad, switch: float):
        self.cma, self.grad, self.switch = cma, grad, switch
        self.popsize = cma.popsize

    def init(self):
        return {"phase": "cmaes", "cmaes": self.cma.init(), "gradient": None}

    def ask(self, state, progress: float) -> Ask:
        if state["phase"] == "cmaes" and progress >= self.switch:
            state["phase"] = "gradient"
            state["gradient"] = self.grad.init(self.cma.favourite(state["cmaes"]))
        s = self._active(state)
        return s.ask(state[s.name], progress)

    def _active(self, state):
        return self.cma if state["phase"] == "cmaes" else self.grad

    def tell(self, state, ask: Ask, told: Told):
        s = self._active(state)
        state[s.name] = s.tell(state[s.name], ask, told)
        return state

    def favourite(self, state) -> np.ndarray:
        s = self._active(state)
        return s.favourite(state[s.name])

    def describe(self, state) -> dict:
        s = self._active(state)
        return {"phase": 0.0 if s is self.cma else 1.0, **s.describe(state[s.name])}


class Injected:
    """CMA-ES whose every population carries one gradient-directed candidate (Hansen's
    injection of external solutions, pycma's ``inject``): each generation the driver also
    takes the gradient of the augmented Lagrangian at CMA-ES's mean on that generation's
    training draws; after ``tell`` the next population gets the point

        m + d,   d = -length sqrt(n) C grad / ||C grad||_{C^-1}

    (the natural-gradient direction in CMA-ES's metric C = sigma^2 diag(D)^2, as long as a
    typical sample's step, ``length <= 1``, so pycma keeps it as given). CMA-ES ranks it
    with its own samples, feasibility first, on the same draws (the long and replayed ones
    included): a step that breaks a constraint only costs a sample; a good one pulls the
    mean. The multipliers follow dual ascent at the mean, as in the gradient loop. The first
    ``start`` generations run without it (the gradient program compiles meanwhile)."""

    name = "hybrid"

    def __init__(self, cma, grad, start: int, length: float):
        self.cma, self.grad, self.start = cma, grad, int(start)
        self.length = min(float(length), 1.0 - 1e-6)  # <= 1: pycma keeps the length
        self.popsize = cma.popsize

    def init(self):
        return {"cmaes": self.cma.init(), "lam": np.zeros(4), "gen": 0, "injected": 0}

    def ask(self, state, progress: float) -> Ask:
        es = state["cmaes"]["es"]
        state["asked"] = es.ask()  # told back as they are: pycma knows its injected point
        ask = Ask(np.asarray(state["asked"], np.float64) + self.cma.theta0)
        if state["gen"] < self.start:
            return ask
        at = self.cma.favourite(state["cmaes"])
        return ask._replace(grad=True, at=at, lam=state["lam"], mu=self.grad.mu)

    def tell(self, state, ask: Ask, told: Told):
        es = state["cmaes"]["es"]
        es.tell(state.pop("asked"), list(rank_key(told.assessment)))
        state["gen"] += 1
        if ask.grad and np.all(np.isfinite(told.grad)) and np.all(np.isfinite(told.g)):
            es = state["cmaes"]["es"]
            d = -self.natural_step(es, told.grad)
            if np.all(np.isfinite(d)):
                es.inject([np.asarray(es.mean) + d])
                state["injected"] += 1
            state["lam"] = np.maximum(0.0, state["lam"] + self.grad.eta * told.g)
        return state

    def natural_step(self, es, grad) -> np.ndarray:
        """``length sqrt(n) C grad / ||C grad||_{C^-1}``: the gradient in CMA-ES's metric,
        scaled to a typical sample's Mahalanobis length."""
        scaling = np.asarray(getattr(es.sigma_vec, "scaling", 1.0), np.float64)
        c = es.sigma**2 * np.asarray(es.sm.variances, np.float64) * scaling**2
        step = c * np.asarray(grad, np.float64)
        norm = float(es.mahalanobis_norm(step))
        if not norm > 0:
            return np.zeros_like(step)
        return step * (self.length * np.sqrt(step.size) / norm)

    def favourite(self, state) -> np.ndarray:
        return self.cma.favourite(state["cmaes"])

    def describe(self, state) -> dict:
        return {**self.cma.describe(state["cmaes"]), "lam_max": float(np.max(state["lam"]))}
