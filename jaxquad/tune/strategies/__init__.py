"""Search strategies behind one ask/tell interface (:class:`~.base.Strategy`): CMA-ES
(pycma), Sobol random search, the optax gradient loop on an augmented Lagrangian, and a
hybrid (CMA-ES for the basin, the gradient to refine). ``make(cfg, theta0, lo, hi)``."""

from jaxquad.tune.strategies.base import Ask, Strategy, Told
from jaxquad.tune.strategies.cmaes import CMAES
from jaxquad.tune.strategies.gradient import Gradient
from jaxquad.tune.strategies.hybrid import Hybrid, Injected
from jaxquad.tune.strategies.random import RandomSearch

__all__ = [
    "Ask", "CMAES", "Gradient", "Hybrid", "Injected", "RandomSearch", "Strategy", "Told", "make",
]  # fmt: skip


def make(cfg, theta0, lo, hi) -> Strategy:
    """The strategy of ``cfg.method`` around the base log-gains ``theta0`` in the box
    ``[lo, hi]`` (log space)."""
    c = cfg.cmaes
    cma = CMAES(theta0, lo, hi, c.popsize, c.sigma, cfg.seed, c.diagonal)
    if cfg.method == "cmaes":
        return cma
    if cfg.method == "random":
        return RandomSearch(theta0, lo, hi, cfg.random.popsize, cfg.random.box, cfg.seed)
    g = cfg.gradient
    grad = Gradient(
        theta0, lo, hi, g.optimizer, g.learning_rate, g.clip_norm, g.penalty, g.dual_step
    )
    if cfg.method == "gradient":
        return grad
    h = cfg.hybrid
    if h.mode == "inject":
        return Injected(cma, grad, h.start, h.length)
    return Hybrid(cma, grad, h.switch)
