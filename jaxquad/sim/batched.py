"""The public, pure, differentiable batched evaluation: seeds x gain sets -> metrics.

:func:`evaluate` is what the tuner differentiates and what :func:`jaxquad.batch.run` runs
chunk by chunk (through :func:`evaluate_pairs`): every (gain set, seed) pair becomes one lane
of *one* rollout in the lanes layout (:mod:`jaxquad.sim.lanes`), its scenario drawn from the
seed (:func:`~jaxquad.plant.family.sample_scenario`). Pair results do not depend on how many
pairs are evaluated together (no operation mixes lanes). Only the controller, the family's
*structure* (slot counts, deterministic, noise on/off) and the rollout configuration are
static (compared by value); gains, fuzzy design, the family's ranges and amplitudes, the
base scenario (plant parameters, reference) and the seeds are traced, per gain set if you
like, so a sweep over any of them never recompiles.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxquad.plant.family import DisturbanceFamily, FamilyStructure, sample_scenario
from jaxquad.plant.references import PolyHarmonicReference
from jaxquad.sim.closed_loop import SimConfig, rollout
from jaxquad.sim.lanes import from_lanes, to_lanes

__all__ = ["evaluate", "evaluate_pairs"]

_FAMILY = DisturbanceFamily()
_CFG = SimConfig()


def evaluate_pairs(
    controller,
    params,
    scenario,
    seeds,
    gains,
    designs=None,
    ranges=None,
    scenarios=None,
    *,
    family: DisturbanceFamily | FamilyStructure,
    cfg: SimConfig,
    shared_ranges=None,
    trajectory: bool = False,
):
    """Metrics (P, ...) of P pairs in one rollout of P lanes (one pair: two lanes, the
    second a copy, so a pair's numbers never depend on P); pure and differentiable.

    ``seeds`` (P,) int; ``gains`` a gains pytree with leaves (P, ...); optional per-pair
    ``designs`` (design pytree, leaves (P, ...); else ``params.design`` is shared),
    ``ranges`` (:class:`~jaxquad.plant.family.FamilyRanges`, leaves (P, ...); else
    ``shared_ranges``, traced ranges for every pair, or the family's own) and ``scenarios``
    (base scenarios, leaves (P, ...); else ``scenario`` is shared). ``family``: a
    :class:`DisturbanceFamily` or, with ``ranges``, just its ``structure``. Per-pair and
    shared ranges of equal values compile to different programs, whose results may differ
    in the last bit (:func:`evaluate` passes per-gain-set ranges, :func:`jaxquad.batch.run`
    shared ones). ``trajectory=True`` (with ``cfg.decimate > 0``) returns ``(metrics,
    trajectory)``, the decimated :class:`~jaxquad.sim.closed_loop.Trajectory` with leaves
    (P, T, ...) (XLA drops the fields the caller does not use).
    """
    if trajectory and cfg.decimate <= 0:
        raise ValueError("evaluate_pairs: trajectory=True needs cfg.decimate > 0")
    if seeds.shape[0] == 1:  # XLA:CPU compiles one lane as scalars, which round differently
        two = lambda t: None if t is None else jax.tree.map(lambda a: jnp.concatenate([a, a]), t)  # noqa: E731
        out = evaluate_pairs(
            controller, params, scenario, two(seeds), two(gains), two(designs), two(ranges),
            two(scenarios), family=family, cfg=cfg, shared_ranges=shared_ranges,
            trajectory=trajectory,
        )  # fmt: skip
        return jax.tree.map(lambda a: a[:1], out)
    structure = family.structure if isinstance(family, DisturbanceFamily) else family
    dtype = scenario.x0.dtype
    r_axis = None if ranges is None else 0
    if ranges is None:
        ranges = shared_ranges
    if ranges is None:
        if not isinstance(family, DisturbanceFamily):
            raise ValueError("evaluate_pairs: a FamilyStructure needs ranges")
        ranges = family.ranges(dtype)
    b_axis, base = (None, scenario) if scenarios is None else (0, scenarios)

    def draw(seed, base, r):
        return sample_scenario(jax.random.key(seed), base, structure, r)

    scs = jax.vmap(draw, in_axes=(0, b_axis, r_axis))(seeds, base, ranges)
    # a shared general reference stays one copy (trailing lane axis 1, like the design):
    # per lane, its segment tables (K x 4 x (D + 1)) were read twice a step from memory
    shared_ref = scenarios is None and isinstance(scenario.reference, PolyHarmonicReference)
    if shared_ref:
        scs = scs._replace(reference=None)
    if designs is None:
        scs, design = to_lanes(scs, params.design)
    else:
        scs, design = to_lanes(scs), to_lanes(designs)
    if shared_ref:
        scs = scs._replace(reference=jax.tree.map(lambda a: a[..., None], scenario.reference))
    p = params._replace(gains=to_lanes(gains), design=design)
    metrics, traj = rollout(controller, p, scs, cfg)
    return (from_lanes(metrics), from_lanes(traj)) if trajectory else from_lanes(metrics)


@functools.partial(jax.jit, static_argnums=0, static_argnames=("structure", "cfg"))
def _evaluate(controller, params, scenario, seeds, sets, *, structure, cfg):
    gains, designs, ranges, scenarios = sets
    seeds = jnp.asarray(seeds, jnp.int32)
    n_g, n_s = jax.tree.leaves(gains)[0].shape[0], seeds.shape[0]

    def per_pair(tree):  # (G, ...) or (1, ...) -> (G * S, ...), gain set outermost
        if tree is None:
            return None
        return jax.tree.map(
            lambda a: jnp.repeat(jnp.broadcast_to(a, (n_g, *a.shape[1:])), n_s, axis=0), tree
        )

    out = evaluate_pairs(
        controller,
        params,
        scenario,
        jnp.tile(seeds, n_g),
        per_pair(gains),
        per_pair(designs),
        per_pair(ranges),
        per_pair(scenarios),
        family=structure,
        cfg=cfg,
    )
    return jax.tree.map(lambda a: a.reshape((n_g, n_s, *a.shape[1:])), out)


def evaluate(
    controller,
    params,
    scenario,
    seeds,
    gain_sets=None,
    design_sets=None,
    family_sets=None,
    scenario_sets=None,
    *,
    family: DisturbanceFamily = _FAMILY,
    cfg: SimConfig = _CFG,
):
    """Metrics of every (gain set, seed) pair, leading axes (G, S).

    Args:
      controller: e.g. ``jaxquad.make("ptcm")[0]`` (static; compared by value).
      params: the controller's ``gains`` + ``design`` pytree.
      scenario: the base :class:`~jaxquad.plant.scenario.Scenario` the family varies.
      seeds: int array (S,), ``0 <= seed < 2**31``; seed k draws ``jax.random.key(k)``.
      gain_sets: gains pytree with a leading axis G (``None``: ``params.gains``, G = 1).
      design_sets, family_sets, scenario_sets: optional per-gain-set fuzzy designs,
        :class:`~jaxquad.plant.family.FamilyRanges` (e.g. ``family.ranges()`` with a
        leading axis: disturbance amplitudes) and base scenarios (plant parameters), each a
        pytree with a leading axis G (or 1, broadcast); ``None``: shared by every run.
      family: the disturbance family; only its ``structure`` is static (its numbers are
        traced), ``DisturbanceFamily(deterministic=True)`` runs ``scenario`` for every seed.
      cfg: the rollout configuration (static); the evaluation is metrics-only.

    Returns the rollout's :class:`~jaxquad.sim.metrics.Metrics` with leading axes (G, S).
    Jitted (equal settings share one program; new values never recompile) and
    differentiable with ``jax.grad`` with respect to every traced argument.
    """
    dtype = scenario.x0.dtype
    if gain_sets is None:
        gain_sets = jax.tree.map(lambda a: jnp.asarray(a)[None], params.gains)
    if family_sets is None:
        family_sets = jax.tree.map(lambda a: a[None], family.ranges(dtype))
    sets = (gain_sets, design_sets, family_sets, scenario_sets)
    return _evaluate(
        controller,
        params,
        scenario,
        seeds,
        sets,
        structure=family.structure,
        cfg=cfg._replace(decimate=0),
    )
