"""float32 polynomial sine/cosine and arcsine against float64 NumPy, and their derivatives."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxquad.numerics import fastmath as fm


@pytest.mark.parametrize("scale", [1.0, 100.0, 1e4])
def test_float32_sincos_within_two_ulps_of_one(scale):
    rng = np.random.default_rng(0)
    x = np.concatenate(
        [rng.uniform(-scale, scale, 200_000), np.arange(-8, 9) * np.pi / 4, [0.0, -0.0]]
    ).astype(np.float32)
    s, c = jax.jit(fm.sincos)(jnp.asarray(x))
    assert s.dtype == c.dtype == jnp.float32
    xd = x.astype(np.float64)  # the float32 argument itself, exactly
    assert np.max(np.abs(np.asarray(s, np.float64) - np.sin(xd))) < 1.2e-7
    assert np.max(np.abs(np.asarray(c, np.float64) - np.cos(xd))) < 1.2e-7


def test_derivatives_are_cos_and_minus_sin():
    x = jnp.linspace(-20.0, 20.0, 101, dtype=jnp.float32)
    ds = jax.vmap(jax.grad(fm.sin))(x)
    dc = jax.vmap(jax.grad(fm.cos))(x)
    np.testing.assert_allclose(ds, np.cos(np.asarray(x, np.float64)), atol=2e-7)
    np.testing.assert_allclose(dc, -np.sin(np.asarray(x, np.float64)), atol=2e-7)


def test_float64_is_jnp_sin_cos():
    x = jnp.linspace(-50.0, 50.0, 1001, dtype=jnp.float64)
    s, c = fm.sincos(x)
    np.testing.assert_array_equal(s, jnp.sin(x))
    np.testing.assert_array_equal(c, jnp.cos(x))


def test_float32_asin_within_two_ulps_against_float64():
    rng = np.random.default_rng(1)
    edges = [-1.0, -0.5, -0.0, 0.0, 0.5, 1.0, np.nextafter(0.5, 1), np.nextafter(0.5, 0), 1e-30]
    x = np.concatenate([rng.uniform(-1, 1, 400_000), edges]).astype(np.float32)
    out = jax.jit(fm.asin)(jnp.asarray(x))
    y = np.asarray(out, np.float64)
    ref = np.arcsin(x.astype(np.float64))
    rel = np.abs(y - ref) / np.maximum(np.abs(ref), np.finfo(np.float32).tiny)
    assert out.dtype == jnp.float32 and np.max(rel) < 3e-7  # jnp.arcsin: 1.7e-7
    assert np.all(np.sign(y) == np.sign(ref))


def test_asin_derivative_and_float64_path():
    x = jnp.linspace(-0.999, 0.999, 201, dtype=jnp.float32)
    d = jax.vmap(jax.grad(fm.asin))(x)
    xd = np.asarray(x, np.float64)
    np.testing.assert_allclose(d, 1 / np.sqrt(1 - xd**2), rtol=3e-6)
    x64 = jnp.linspace(-1.0, 1.0, 1001, dtype=jnp.float64)
    np.testing.assert_array_equal(fm.asin(x64), jnp.arcsin(x64))
