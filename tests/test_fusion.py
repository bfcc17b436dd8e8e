"""``jaxquad.numerics.fusion.materialize``: exact, derivative 1, and a division XLA keeps."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxquad.numerics.fusion import materialize


def test_materialize_is_the_identity_bit_for_bit():
    dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    fi = np.finfo(dtype)
    x = np.array(
        [0.0, -0.0, 1.0, -2.5, fi.max, -fi.max, fi.tiny, -fi.tiny, np.inf, -np.inf, np.nan, 1e-3],
        dtype,
    )
    y = np.asarray(jax.jit(materialize)(jnp.asarray(x)))
    np.testing.assert_array_equal(y.view(np.uint8), x.view(np.uint8))  # signs of 0 and NaN too


def test_materialize_has_derivative_one():
    x = jnp.linspace(-3.0, 3.0, 7)
    g = jax.grad(lambda v: jnp.sum(jnp.sin(materialize(v))))(x)
    np.testing.assert_array_equal(g, jnp.cos(x))
    _, t = jax.jvp(materialize, (x,), (jnp.full_like(x, 2.0),))
    np.testing.assert_array_equal(t, 2.0)


def test_materialize_survives_compilation_as_a_division():
    """XLA must not fold the divisor: the optimised program still divides (the point of the
    function is the fusion boundary the division makes)."""

    def f(x):
        s = materialize(x * x + 1.0)
        return s * 2.0 + s * 3.0

    hlo = jax.jit(f).lower(jnp.ones(16)).compile().as_text()
    assert " divide(" in hlo
