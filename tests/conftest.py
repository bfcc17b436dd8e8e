"""Numerics for the suite: x64 is enabled so reference tests can ask for float64 explicitly;
code under test is always called with explicit dtypes. Tolerances per dtype live in TOL.

``JAXQUAD_TEST_X64=0`` leaves x64 off (the default user path) and collects only the float32
suite in ``tests/f32``; otherwise ``tests/f32`` is skipped at collection. ``make test`` runs
both: ``pytest`` and ``JAXQUAD_TEST_X64=0 pytest tests/f32``.
"""

import os
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

X64 = os.environ.get("JAXQUAD_TEST_X64", "1") != "0"
F32_DIR = Path(__file__).parent / "f32"

if X64:
    jax.config.update("jax_enable_x64", True)


def pytest_ignore_collect(collection_path, config):
    in_f32 = collection_path == F32_DIR or F32_DIR in collection_path.parents
    if X64 and in_f32:
        return True
    if not X64 and not in_f32 and collection_path.suffix == ".py":
        return True
    return None


#: relative / absolute tolerances by dtype, for comparisons against float64 references
TOL = {
    jnp.float32: dict(rtol=1e-5, atol=1e-6),
    jnp.float64: dict(rtol=1e-10, atol=1e-12),
}


@pytest.fixture(params=[jnp.float32, jnp.float64], ids=["f32", "f64"])
def dtype(request):
    return request.param
