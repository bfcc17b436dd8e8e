"""Gain tuning under constraints (``jaxquad tune``; docs/tuning.md).

``jaxquad.tune.tune(cfg, out)`` runs the whole workflow (study, outputs, test evaluation).

Modules: :mod:`~jaxquad.tune.config` (TOML schema), :mod:`~jaxquad.tune.params` (log-gain
decision variables), :mod:`~jaxquad.tune.objective` (risk, constraints, ranking, the
augmented Lagrangian), :mod:`~jaxquad.tune.problem` (the evaluations on the public batched
evaluation), :mod:`~jaxquad.tune.strategies` (CMA-ES, random, gradient, hybrid behind one
ask/tell interface), :mod:`~jaxquad.tune.study` (budget, validation, the pick,
checkpoints), :mod:`~jaxquad.tune.heldout` (the test evaluation),
:mod:`~jaxquad.tune.outputs`; the command is :mod:`jaxquad.cli.tune`. Importing it
initialises nothing.
"""

from jaxquad.tune.api import TuneOutcome, tune
from jaxquad.tune.config import TuneConfig, load_tune_config, parse_tune_config
from jaxquad.tune.params import GainSpace, gain_space
from jaxquad.tune.problem import Problem, make_problem
from jaxquad.tune.study import StudyResult, run_study

__all__ = [
    "GainSpace",
    "Problem",
    "StudyResult",
    "TuneConfig",
    "TuneOutcome",
    "gain_space",
    "load_tune_config",
    "make_problem",
    "parse_tune_config",
    "run_study",
    "tune",
]
