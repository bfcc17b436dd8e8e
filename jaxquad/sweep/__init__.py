"""Parameter sweeps: ``jaxquad sweep`` (chunked, resumable, sharded, multi-process) and
``jaxquad merge``; the reference is ``docs/sweeps.md``.

:func:`sweep` runs a whole sweep in this process and returns its tables and figure (the
notebooks' entry point).

:func:`load_sweep_config` validates a sweep TOML, :func:`points` generates its points,
:func:`jaxquad.sweep.run.run_chunks` evaluates chunks of points (one
:func:`jaxquad.evaluate` call each) and :mod:`jaxquad.sweep.outputs` writes the tables.
"""

from jaxquad.sweep.api import SweepOutcome, sweep
from jaxquad.sweep.config import SweepConfig, load_sweep_config, parse_sweep_config
from jaxquad.sweep.space import Space, points

__all__ = [
    "SweepConfig",
    "SweepOutcome",
    "Space",
    "load_sweep_config",
    "parse_sweep_config",
    "points",
    "sweep",
]
