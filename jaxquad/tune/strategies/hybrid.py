"""CMA-ES for the basin, then the gradient loop from CMA-ES's mean: the switch comes when
``switch`` of the budget is spent (the generation it happened at is in the state, so a
resumed run keeps it)."""

from __future__ import annotations

import numpy as np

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
