"""Numerics for the suite: x64 is enabled so reference tests can ask for float64 explicitly;
code under test is always called with explicit dtypes. Tolerances per dtype live in TOL."""

import jax
import jax.numpy as jnp
import pytest

jax.config.update("jax_enable_x64", True)

#: relative / absolute tolerances by dtype, for comparisons against float64 references
TOL = {
    jnp.float32: dict(rtol=1e-5, atol=1e-6),
    jnp.float64: dict(rtol=1e-10, atol=1e-12),
}


@pytest.fixture(params=[jnp.float32, jnp.float64], ids=["f32", "f64"])
def dtype(request):
    return request.param
