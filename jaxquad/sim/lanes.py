"""The lanes layout, the batch engine's contract, stated once.

Every function of the closed loop (plant, disturbances, reference, controllers, fuzzy
systems, metrics) indexes and reduces its *leading* axes only, so every array may carry the
same trailing lane shape: a rollout on a scenario whose ``x0`` is (12, L) runs L closed loops
at once, every per-run scalar an (L,) vector, every (6,) vector (6, L), and so on. Per-run
leaves (scenario, gains) then have the trailing L; leaves shared by all lanes (the fuzzy
design) have a trailing 1. Lane ``i`` computes exactly the arithmetic of an unbatched rollout
of its own leaves, and no operation mixes lanes, so a pair's result is the same whatever the
lane width. ``tests/test_batch.py`` (``test_lanes_match_unbatched_rollouts``,
``test_same_pair_bit_identical_whatever_lane_width``) and ``tests/test_gradients.py``
(``test_lanes_gradient_matches_per_lane_gradients``) check the lanes rollout against
unbatched rollouts of each lane's own leaves.

Why not ``vmap``: with the runs outermost a step is hundreds of small kernels over (L, 3),
(L, 9), (L, 3, 6, 3) arrays that XLA:CPU vectorises badly; with the runs innermost each
operation is one contiguous loop over L (3.5x faster, docs/performance.md).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["to_lanes", "from_lanes"]


def to_lanes(tree, shared=None):
    """Leaves of ``tree`` (L, ...) become (..., L); leaves of ``shared`` (the same for every
    lane) get a trailing axis of 1. Returns ``tree`` or ``(tree, shared)``."""
    lanes = jax.tree.map(lambda a: jnp.moveaxis(a, 0, -1), tree)
    return lanes if shared is None else (lanes, jax.tree.map(lambda a: a[..., None], shared))


def from_lanes(tree):
    """Inverse of :func:`to_lanes` for per-lane leaves: (..., L) -> (L, ...)."""
    return jax.tree.map(lambda a: jnp.moveaxis(a, -1, 0), tree)
