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


def test_materialize_mask_is_the_mask_and_a_division_xla_keeps():
    from jaxquad.numerics.fusion import materialize_mask

    p = jnp.asarray([True, False, True, True, False])
    np.testing.assert_array_equal(jax.jit(materialize_mask)(p), p)
    hlo = jax.jit(lambda x: materialize_mask(x > 0.0) & (x < 2.0)).lower(jnp.ones(8))
    assert " divide(" in hlo.compile().as_text()


def _prims(jaxpr) -> set[str]:
    names = set()
    for e in jaxpr.eqns:
        names.add(e.primitive.name)
        for v in e.params.values():
            for sub in v if isinstance(v, (list, tuple)) else [v]:
                if hasattr(sub, "jaxpr"):
                    names |= _prims(sub.jaxpr)
    return names


def test_unroll_is_the_slices_and_its_transpose_one_concatenate():
    """``unroll``'s cotangent is the stack of the rows' cotangents (closed form), built by
    one concatenate: a pad per row (``index_in_dim``'s transpose) is what it replaces."""
    from jaxquad.numerics.unrolled import unroll

    a = jnp.arange(24.0).reshape(2, 3, 4)
    for axis in (0, 1, -1):
        rows = unroll(a, axis)
        np.testing.assert_array_equal(jnp.stack(rows, axis), a)
        w = jnp.arange(1.0, a.shape[axis] + 1.0)

        def f(x, w=w, axis=axis):
            return sum(wi * jnp.sum(r) for wi, r in zip(w, unroll(x, axis), strict=True))

        others = [i for i in range(3) if i != axis % 3]
        expect = jnp.broadcast_to(jnp.expand_dims(w, others), a.shape)
        np.testing.assert_array_equal(jax.grad(f)(a), expect)
        prims = _prims(jax.make_jaxpr(jax.grad(f))(a).jaxpr)
        assert "concatenate" in prims and "pad" not in prims, prims


def test_broadcast_unrolled_is_broadcast_to_and_its_transpose_a_chain_of_adds():
    """Forward the broadcast itself; the cotangent the sum over the broadcast axes (closed
    form, small integers: exact), with no ``reduce_sum`` for axes up to MAX_COPIES."""
    from jaxquad.numerics.unrolled import broadcast_unrolled

    a = jnp.arange(1.0, 7.0).reshape(2, 1, 3)
    shape = (4, 2, 5, 3)
    np.testing.assert_array_equal(broadcast_unrolled(a, shape), jnp.broadcast_to(a, shape))
    ct = jnp.arange(float(np.prod(shape))).reshape(shape)
    (g,) = jax.vjp(lambda x: broadcast_unrolled(x, shape), a)[1](ct)
    np.testing.assert_array_equal(g, ct.sum((0, 2))[:, None, :])  # small integers: exact
    prims = _prims(jax.make_jaxpr(jax.vjp(lambda x: broadcast_unrolled(x, shape), a)[1])(ct).jaxpr)
    assert "reduce_sum" not in prims, prims
    # forward mode too (the type reduction is differentiated both ways)
    _, t = jax.jvp(lambda x: broadcast_unrolled(x, shape), (a,), (2.0 * a,))
    np.testing.assert_array_equal(t, jnp.broadcast_to(2.0 * a, shape))
    # an axis longer than MAX_COPIES (the lanes) broadcasts as usual
    wide = broadcast_unrolled(jnp.ones((1, 3)), (64, 3))
    np.testing.assert_array_equal(wide, jnp.ones((64, 3)))
