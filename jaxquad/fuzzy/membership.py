"""Type-1 and interval type-2 Gaussian membership functions (Mendel & John, 2002).

An IT2 Gaussian set here has an uncertain mean ``m in [mean_lo, mean_hi]`` and an uncertain
standard deviation ``sigma in [sigma_lo, sigma_hi]``; its footprint of uncertainty is the union
of all those Gaussians. The two classic special cases are

* uncertain standard deviation: ``mean_lo == mean_hi``;
* uncertain mean: ``sigma_lo == sigma_hi`` -- the upper MF is exactly 1 on
  ``[mean_lo, mean_hi]`` (also when ``mean_lo == mean_hi``, at that point).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from jaxquad.numerics.unrolled import broadcast_unrolled

__all__ = [
    "IT2Gaussian",
    "gaussian",
    "it2_gaussian",
    "it2_gaussian_uncertain_std",
    "it2_gaussian_uncertain_mean",
]


class IT2Gaussian(NamedTuple):
    """Parameters of ``n`` IT2 Gaussian sets on one input; each field has shape (n,)."""

    mean_lo: Array
    mean_hi: Array
    sigma_lo: Array
    sigma_hi: Array

    @classmethod
    def uncertain_std(cls, centers, sigma_lo, sigma_hi, dtype=jnp.float32) -> IT2Gaussian:
        c = jnp.asarray(centers, dtype)
        return cls(
            c,
            c,
            jnp.broadcast_to(jnp.asarray(sigma_lo, dtype), c.shape),
            jnp.broadcast_to(jnp.asarray(sigma_hi, dtype), c.shape),
        )

    @classmethod
    def uncertain_mean(cls, mean_lo, mean_hi, sigma, dtype=jnp.float32) -> IT2Gaussian:
        lo, hi = jnp.asarray(mean_lo, dtype), jnp.asarray(mean_hi, dtype)
        s = jnp.broadcast_to(jnp.asarray(sigma, dtype), lo.shape)
        return cls(lo, hi, s, s)


def gaussian(x: Array, mean: Array, sigma: Array) -> Array:
    """Type-1 Gaussian ``exp(-(x - mean)^2 / (2 sigma^2))``."""
    return jnp.exp(-0.5 * jnp.square((x - mean) / sigma))


def it2_gaussian_uncertain_std(x, mean, sigma_lo, sigma_hi) -> tuple[Array, Array]:
    """Lower and upper MF of a Gaussian with ``sigma in [sigma_lo, sigma_hi]``."""
    return gaussian(x, mean, sigma_lo), gaussian(x, mean, sigma_hi)


def it2_gaussian_uncertain_mean(x, mean_lo, mean_hi, sigma) -> tuple[Array, Array]:
    """Lower and upper MF of a Gaussian with ``mean in [mean_lo, mean_hi]`` (Mendel 2001).

    Upper: ``N(mean_lo)`` left of ``mean_lo``, exactly 1 on ``[mean_lo, mean_hi]``,
    ``N(mean_hi)`` right of it. Lower: ``N(mean_hi)`` left of the midpoint, ``N(mean_lo)``
    right of it.
    """
    return it2_gaussian(x, IT2Gaussian(mean_lo, mean_hi, sigma, sigma))


def it2_gaussian(x: Array, p: IT2Gaussian) -> tuple[Array, Array]:
    """Lower and upper membership grades of scalar ``x`` in each set of ``p``; shapes (n,).

    Upper MF: nearest admissible mean with the widest sigma (1 inside the mean interval).
    Lower MF: farthest admissible mean with the narrowest sigma.
    """
    # x against every set: a broadcast whose cotangent is a chain of adds, not a reduce
    x = broadcast_unrolled(x, jnp.broadcast_shapes(jnp.shape(x), jnp.shape(p.mean_lo)))
    nearest = jnp.clip(x, p.mean_lo, p.mean_hi)
    upper = gaussian(x, nearest, p.sigma_hi)
    farthest = jnp.where(x <= 0.5 * (p.mean_lo + p.mean_hi), p.mean_hi, p.mean_lo)
    lower = gaussian(x, farthest, p.sigma_lo)
    return lower, upper
