"""Numerics for the suite: x64 is enabled so reference tests can ask for float64 explicitly;
code under test is always called with explicit dtypes. Tolerances per dtype live in TOL."""

import os

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)

#: relative / absolute tolerances by dtype, for comparisons against float64 references
TOL = {
    jnp.float32: dict(rtol=1e-5, atol=1e-6),
    jnp.float64: dict(rtol=1e-10, atol=1e-12),
}


@pytest.fixture(params=[jnp.float32, jnp.float64], ids=["f32", "f64"])
def dtype(request):
    return request.param
