"""Helpers shared by the test modules (the independent NumPy references live in
``tests/reference/``)."""

import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def f64(a) -> np.ndarray:
    """A NumPy float64 copy (for comparisons against float64 references)."""
    return np.asarray(a, np.float64)


def calm(sc):
    """The scenario with every disturbance and parameter variation switched off."""
    zero = lambda tree: jax.tree.map(jnp.zeros_like, tree)  # noqa: E731
    return sc._replace(disturbance=zero(sc.disturbance), variation=zero(sc.variation))


def cli_env(**extra) -> dict:
    """The environment of a CLI subprocess, as a user runs it: this checkout on the path, x64
    off, the default device count (one host device per core, set by the CLI: a report runs
    one chunk per device at once), the suite's compilation cache and compiler setting
    (conftest.py; a test marked ``optimized`` hands its subprocesses optimised programs)."""
    env = dict(os.environ, **extra)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.pop("JAX_ENABLE_X64", None)
    return env
