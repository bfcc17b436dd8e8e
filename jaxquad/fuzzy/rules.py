"""Grid rule bases and their firing intervals (Eq. 2, product t-norm)."""

from __future__ import annotations

from collections.abc import Sequence

from jax import Array

from jaxquad.fuzzy.membership import IT2Gaussian, gaussian, it2_gaussian

__all__ = ["grid_product", "firing_interval", "firing_type1"]


def grid_product(grades: Sequence[Array]) -> Array:
    """Product t-norm over the full grid of rules: (n1,), (n2,), ... -> (n1 * n2 * ...,).

    Rules are ordered row-major: the first input varies slowest.
    """
    w = grades[0]
    for g in grades[1:]:
        w = (w[:, None] * g[None, :]).reshape(-1)
    return w


def firing_interval(x: Array, sets: Sequence[IT2Gaussian]) -> tuple[Array, Array]:
    """Eq. 2: firing interval ``[w_l^j, w_r^j]`` of every grid rule for inputs ``x`` (n,).

    ``sets[i]`` holds the IT2 sets of input ``i``. Returns ``(w_lower, w_upper)``, each (M,).
    """
    lows, ups = zip(*(it2_gaussian(x[i], s) for i, s in enumerate(sets)), strict=True)
    return grid_product(lows), grid_product(ups)


def firing_type1(x: Array, centers: Sequence[Array], sigmas: Sequence[Array]) -> Array:
    """Type-1 firing strengths of a grid rule base with Gaussian MFs; (M,)."""
    return grid_product(
        [gaussian(x[i], c, s) for i, (c, s) in enumerate(zip(centers, sigmas, strict=True))]
    )
