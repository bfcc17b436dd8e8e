"""Vectorisable sine, cosine and arcsine for the closed loop's float32 hot path.

XLA:CPU lowers ``sin``/``cos`` to scalar library calls: about 4 ns per element on the
development machine, against 0.5 ns for both of :func:`sincos` below (``jaxquad bench``:
the plant and disturbances evaluate about 60 of them per closed-loop step). In float32,
:func:`sincos` reduces the argument by ``pi/2`` in three parts (Cody-Waite) and evaluates the
Cephes ``sinf``/``cosf`` minimax polynomials on ``[-pi/4, pi/4]``: absolute error below
1.2e-7 (two float32 ulps at 1) for ``|x| <= 1e4`` (tested; the rollout's arguments are
``w t + p`` with ``w t`` up to a few thousand rad). Every other dtype (float64) uses
``jnp.sin``/``jnp.cos`` unchanged. Both are differentiable: the derivative of the polynomial
pair is taken through the identities ``sin' = cos`` and ``cos' = -sin`` (a ``custom_jvp``),
so gradients are as accurate as the values.

:func:`asin` likewise: XLA lowers ``arcsin`` to an ``atan2``, a scalar library call (15 ns
per element with its fusion, measured in the closed loop's Eq. 10 step). In float32 it is the
Cephes ``asinf`` minimax polynomial on ``|x| <= 1/2`` and ``pi/2 - 2 asin(sqrt((1 - |x|) / 2))``
above: error below 3e-7 relative (two ulps) on ``[-1, 1]`` (tested), derivative
``1 / sqrt(1 - x^2)``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

__all__ = ["sincos", "sin", "cos", "asin"]

_TWO_OVER_PI = np.float32(2 / np.pi)
# pi/2 = _C1 + _C2 + _C3, _C1 and _C2 with few mantissa bits so that j * _C1, j * _C2 are exact
_C1, _C2, _C3 = (
    np.float32(1.5703125),
    np.float32(4.837512969970703125e-4),
    np.float32(7.54978995489188216e-8),
)
_S = (np.float32(-1.9515295891e-4), np.float32(8.3321608736e-3), np.float32(-1.6666654611e-1))
_C = (np.float32(2.443315711809948e-5), np.float32(-1.388731625493765e-3))
_C0 = np.float32(4.166664568298827e-2)
_A = tuple(
    np.float32(a) for a in (4.2163199048e-2, 2.4181311049e-2, 4.5470025998e-2, 7.4953002686e-2)
)
_A4 = np.float32(1.6666752422e-1)
_PI_2 = np.float32(np.pi / 2)


def _poly_sincos(x: Array) -> tuple[Array, Array]:
    j = jnp.round(x * _TWO_OVER_PI)
    r = ((x - j * _C1) - j * _C2) - j * _C3
    z = r * r
    s = ((_S[0] * z + _S[1]) * z + _S[2]) * z * r + r
    c = ((_C[0] * z + _C[1]) * z + _C0) * z * z - np.float32(0.5) * z + np.float32(1.0)
    q = j.astype(jnp.int32) & 3
    sin_x = jnp.where(q == 0, s, jnp.where(q == 1, c, jnp.where(q == 2, -s, -c)))
    cos_x = jnp.where(q == 0, c, jnp.where(q == 1, -s, jnp.where(q == 2, -c, s)))
    return sin_x, cos_x


@jax.custom_jvp
def _sincos32(x: Array) -> tuple[Array, Array]:
    return _poly_sincos(x)


@_sincos32.defjvp
def _sincos32_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = _poly_sincos(x)
    return (s, c), (c * dx, -s * dx)


def sincos(x: Array) -> tuple[Array, Array]:
    """``(sin x, cos x)``: the polynomial pair in float32, ``jnp.sin``/``jnp.cos`` otherwise."""
    x = jnp.asarray(x)
    if x.dtype == jnp.float32:
        return _sincos32(x)
    return jnp.sin(x), jnp.cos(x)


def sin(x: Array) -> Array:
    return sincos(x)[0]


def cos(x: Array) -> Array:
    return sincos(x)[1]


def _poly_asin(x: Array) -> Array:
    a = jnp.abs(x)
    big = a > np.float32(0.5)
    z = jnp.where(big, np.float32(0.5) * (np.float32(1.0) - a), a * a)
    r = jnp.where(big, jnp.sqrt(z), a)
    p = (((_A[0] * z + _A[1]) * z + _A[2]) * z + _A[3]) * z + _A4
    y = p * z * r + r
    y = jnp.where(big, _PI_2 - (y + y), y)
    return jnp.where(x < 0, -y, y)


@jax.custom_jvp
def _asin32(x: Array) -> Array:
    return _poly_asin(x)


@_asin32.defjvp
def _asin32_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    return _poly_asin(x), dx * jax.lax.rsqrt((np.float32(1.0) - x) * (np.float32(1.0) + x))


def asin(x: Array) -> Array:
    """``arcsin x`` for ``|x| <= 1``: the polynomial in float32, ``jnp.arcsin`` otherwise."""
    x = jnp.asarray(x)
    if x.dtype == jnp.float32:
        return _asin32(x)
    return jnp.arcsin(x)
