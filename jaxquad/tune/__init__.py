"""Gain tuning by gradient descent through the closed loop (``jaxquad tune``; docs/tuning.md).

``jaxquad.tune.tune(cfg, out)`` runs the whole workflow (tune, write, held-out evaluation).

Modules: :mod:`~jaxquad.tune.config` (TOML schema), :mod:`~jaxquad.tune.params` (log-gain
decision variables), :mod:`~jaxquad.tune.loss`, :mod:`~jaxquad.tune.problem`,
:mod:`~jaxquad.tune.loop` (optax multi-start loop, checkpoints), :mod:`~jaxquad.tune.search`
(random-search baseline), :mod:`~jaxquad.tune.heldout`, :mod:`~jaxquad.tune.outputs`,
:mod:`~jaxquad.tune.cli`. Importing it initialises nothing.
"""

from jaxquad.tune.api import TuneOutcome, tune
from jaxquad.tune.config import TuneConfig, load_tune_config, parse_tune_config
from jaxquad.tune.loop import TuneResult, make_optimizer, run_gradient
from jaxquad.tune.loss import TERMS, loss_terms
from jaxquad.tune.params import GainSpace, gain_space
from jaxquad.tune.problem import Problem, make_problem, objective

__all__ = [
    "GainSpace",
    "Problem",
    "TERMS",
    "TuneConfig",
    "TuneOutcome",
    "TuneResult",
    "gain_space",
    "load_tune_config",
    "loss_terms",
    "make_optimizer",
    "make_problem",
    "objective",
    "parse_tune_config",
    "run_gradient",
    "tune",
]
