"""Random search: scrambled Sobol points log-uniform in ``box`` x the base gains (within
the search box), ``popsize`` per generation; the favourite is the best set of the last
generation by feasibility first (each generation has fresh draws, so sets of different
generations are compared on validation, not here)."""

from __future__ import annotations

import numpy as np

from jaxquad.tune.objective import rank_key
from jaxquad.tune.strategies.base import Ask, Told

__all__ = ["RandomSearch"]


class RandomSearch:
    name = "random"

    def __init__(self, theta0, lo, hi, popsize: int, box, seed: int):
        self.theta0, self.lo, self.hi = np.asarray(theta0), np.asarray(lo), np.asarray(hi)
        self.popsize, self.box, self.seed = popsize, np.log(box), seed

    def init(self):
        return {"drawn": 0, "best": self.theta0.copy()}

    def ask(self, state, progress: float) -> Ask:
        from scipy.stats import qmc

        n = len(self.theta0)
        sob = qmc.Sobol(n, scramble=True, seed=self.seed)
        if state["drawn"]:
            sob.fast_forward(state["drawn"])
        u = sob.random(self.popsize)
        x = self.theta0 + self.box[0] + u * (self.box[1] - self.box[0])
        return Ask(np.clip(x, self.lo, self.hi))

    def tell(self, state, ask: Ask, told: Told):
        best = ask.thetas[int(np.argmin(rank_key(told.assessment)))]
        return {"drawn": state["drawn"] + len(ask.thetas), "best": best}

    def favourite(self, state) -> np.ndarray:
        return state["best"]

    def describe(self, state) -> dict:
        return {}
