"""CMA-ES by pycma (Hansen's reference implementation: step-size and covariance adaptation,
box bounds by its boundary handler), asked and told one generation at a time. Fitness is
feasibility first (:func:`~jaxquad.tune.objective.rank_key`); CMA-ES uses ranks only.

The rng is a NumPy ``Generator`` of ``seed`` handed to pycma as its sampler (no global
state), so the pickled state holds everything a resumed run needs."""

from __future__ import annotations

import numpy as np

from jaxquad.tune.objective import rank_key
from jaxquad.tune.strategies.base import Ask, Told

__all__ = ["CMAES"]


class _Normal:
    """pycma's ``randn(*shape)`` from a Generator (picklable, unlike a lambda)."""

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)

    def __call__(self, *shape):
        return self.rng.standard_normal(shape)


class CMAES:
    name = "cmaes"

    def __init__(self, theta0, lo, hi, popsize: int, sigma: float, seed: int, diagonal=False):
        self.theta0, self.lo, self.hi = np.asarray(theta0), np.asarray(lo), np.asarray(hi)
        self.popsize, self.sigma, self.seed, self.diagonal = popsize, sigma, seed, diagonal

    def init(self, x0=None):
        import cma

        x0 = self.theta0 if x0 is None else np.asarray(x0)
        opts = {
            "popsize": self.popsize,
            "bounds": [list(self.lo - self.theta0), list(self.hi - self.theta0)],
            "randn": _Normal(self.seed),
            "seed": self.seed + 1,  # pycma seeds np.random with it; nothing draws from it
            "verbose": -9,
            "tolfun": 0,
            "tolfunhist": 0,
            "tolflatfitness": 10**9,
            "tolstagnation": 10**9,
            "tolx": 0,
            "CMA_diagonal": bool(self.diagonal),
        }
        state = np.random.get_state()
        try:
            es = cma.CMAEvolutionStrategy(x0 - self.theta0, self.sigma, opts)
        finally:
            np.random.set_state(state)  # leave the caller's global rng as it was
        return {"es": es}

    def ask(self, state, progress: float) -> Ask:
        x = np.asarray(state["es"].ask(), np.float64)
        return Ask(x + self.theta0)

    def tell(self, state, ask: Ask, told: Told):
        fit = rank_key(told.assessment)
        state["es"].tell(list(ask.thetas - self.theta0), list(fit))
        return state

    def favourite(self, state) -> np.ndarray:
        es = state["es"]
        return np.clip(np.asarray(es.mean) + self.theta0, self.lo, self.hi)

    def describe(self, state) -> dict:
        return {"sigma": float(state["es"].sigma)}
