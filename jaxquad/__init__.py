"""jaxquad: a JAX-vectorised batch simulator for the IT2 adaptive fuzzy sliding-mode quadrotor
controller of Nafia et al. (2018).

The common path, one import::

    import jaxquad as jq
    ctrl, params, scenario = jq.make("ptcm")                       # Table 2, paper scenario
    metrics, traj = jq.rollout(ctrl, params, scenario, jq.SimConfig(duration=10.0, decimate=10))
    m = jq.evaluate(ctrl, params, scenario, jnp.arange(64), gain_sets,
                    family=jq.DisturbanceFamily(), cfg=jq.SimConfig(duration=20.0))
    res = jq.batch.run(ctrl, params, gain_sets, range(4096), family=jq.DisturbanceFamily())

``evaluate`` is pure, jitted and differentiable (seeds x gain sets -> metrics (G, S, ...));
``batch.run`` is the host-side engine (chunks, devices, tables, progress);
``load_results(DIR)`` reads the per-run tables of a sweep or report folder (Parquet, as
pyarrow tables; ``.to_pandas()`` with pandas installed). Importing jaxquad
initialises no JAX backend, switches no ``jax.config`` flag and picks no plotting backend.
"""

from jaxquad import batch, fuzzy
from jaxquad._version import __version__ as __version__
from jaxquad.api import make, rollout
from jaxquad.batch import grid_gains, stack_gains
from jaxquad.config import Config, ConfigError, enable_x64_if_needed, load_config
from jaxquad.control.cmtc import CMTCParams, cmtc
from jaxquad.control.params import AXES, cmtc_gains, default_design, ptcm_gains
from jaxquad.control.ptcm import PTCMParams, ptcm
from jaxquad.control.registry import CONTROLLERS
from jaxquad.plant import DisturbanceFamily, Scenario, family, paper_scenario
from jaxquad.sim import SimConfig, evaluate, from_lanes, to_lanes
from jaxquad.tables import Results, load_results

__all__ = [
    "AXES",
    "CMTCParams",
    "CONTROLLERS",
    "Config",
    "ConfigError",
    "DisturbanceFamily",
    "PTCMParams",
    "Results",
    "Scenario",
    "SimConfig",
    "batch",
    "cmtc",
    "cmtc_gains",
    "default_design",
    "enable_x64_if_needed",
    "evaluate",
    "family",
    "from_lanes",
    "fuzzy",
    "grid_gains",
    "load_config",
    "load_results",
    "make",
    "paper_scenario",
    "ptcm",
    "ptcm_gains",
    "rollout",
    "stack_gains",
    "to_lanes",
]
