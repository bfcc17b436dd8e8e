"""jaxquad: a JAX-vectorised batch simulator for the IT2 adaptive fuzzy sliding-mode quadrotor
controller of Nafia et al. (2018).

Public API: the scenario and rollout (:func:`paper_scenario`, :class:`SimConfig`,
:func:`rollout`), the controllers (:func:`ptcm`, :func:`cmtc` with their parameter pytrees),
configuration (:func:`load_config`), and the modules :mod:`jaxquad.fuzzy`,
:mod:`jaxquad.family`, :mod:`jaxquad.batch`.
"""

from jaxquad import batch, family, fuzzy
from jaxquad.config import Config, ConfigError, load_config
from jaxquad.control.cmtc import CMTCParams, cmtc
from jaxquad.control.params import cmtc_gains, default_design, ptcm_gains
from jaxquad.control.ptcm import PTCMParams, ptcm
from jaxquad.scenario import Scenario, paper_scenario
from jaxquad.sim import SimConfig, rollout

__version__ = "0.1.0"

__all__ = [
    "CMTCParams",
    "Config",
    "ConfigError",
    "PTCMParams",
    "Scenario",
    "SimConfig",
    "batch",
    "cmtc",
    "cmtc_gains",
    "default_design",
    "family",
    "fuzzy",
    "load_config",
    "paper_scenario",
    "ptcm",
    "ptcm_gains",
    "rollout",
]
