"""Batch evaluation of every (seed, gain set) pair: chunked, spread over devices, metrics-only.

:func:`run` flattens the requested pairs (``mode="grid"``: all seeds x all gain sets, gain
set outermost; ``mode="zip"``: seed i with gain set i) and evaluates them chunk by chunk.
Each chunk's pair axis is laid out over a 1-D ``Mesh`` of devices (``device_put`` with a
``NamedSharding``); every device runs one single-device program on its shard, all devices at
once (asynchronous dispatch). In that program a ``lax.map`` walks blocks of exactly ``lanes``
pairs; each block is the public batched evaluation
(:func:`~jaxquad.sim.batched.evaluate_pairs`): scenarios drawn from their seeds, run as *one*
:func:`~jaxquad.sim.rollout` in the lanes layout (every per-run
quantity an (..., lanes) array, lanes innermost; see :mod:`jaxquad.sim`), which XLA:CPU
vectorises far better than a ``vmap`` of the rollout. The last chunk is padded with
copies of the first pair. Several CPU devices need
``XLA_FLAGS=--xla_force_host_platform_device_count=N`` set before jax is imported; the same
code serves one or several GPUs.

Reproducibility: in the lanes layout no operation mixes lanes (every reduction runs over a
semantic axis), so the result of pair (seed k, gain set j) is bit-identical whatever the
batch size, chunk size, lane width or device count (tested), for a given backend, dtype,
controller and config. Each device runs a one-device program on its shard because an
SPMD-partitioned program (``jit`` over sharded inputs, or ``shard_map``) is optimised
differently and changes the last bits (measured; so did a ``vmap`` of varying width, whose
reductions XLA:CPU orders by operand shape). Diverged runs are flagged and frozen by the
rollout and never touch other lanes.

Programs are cached on the static things, all compared by value (controller name and
options, family, config, lanes, per-device chunk, device, shapes, dtypes), in a bounded LRU
cache (:data:`CACHE_SIZE` programs): new gain values or seeds never recompile. With N
devices there are N compiles of the same program, run in parallel threads.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P
from tqdm.auto import tqdm

from jaxquad.batch.gains import grid_gains, stack_gains
from jaxquad.batch.results import BatchResult, columns, leaf_name
from jaxquad.batch.table import Table, read_csv
from jaxquad.plant.family import DisturbanceFamily, check_family, sample_scenario
from jaxquad.plant.scenario import Scenario, cast, paper_scenario
from jaxquad.sim.batched import evaluate_pairs
from jaxquad.sim.closed_loop import SimConfig, rollout
from jaxquad.sim.lanes import from_lanes, to_lanes
from jaxquad.sim.metrics import Metrics

__all__ = [
    "run",
    "trajectories",
    "BatchResult",
    "Table",
    "read_csv",
    "stack_gains",
    "grid_gains",
    "cache_info",
    "compile_per_device",
    "signature",
    "CACHE_SIZE",
    "DEFAULT_LANES",
    "DEFAULT_CHUNK",
    "to_lanes",
    "from_lanes",
]

#: most pairs per device per block (the lane width), by platform; fewer when the batch is
#: smaller (CPU: 2048 measured best, 512-2048 within 15 %; GPU: not measured)
DEFAULT_LANES = {"cpu": 2048, "gpu": 65536}
#: pairs per dispatched chunk (rounded up to ``lanes * n_devices``), by platform
DEFAULT_CHUNK = {"cpu": 4096, "gpu": 262144}
_COUNTERS = {"traces": 0, "compiles": 0}
#: most compiled programs kept (least recently used evicted first)
CACHE_SIZE = 32
_CACHE: OrderedDict = OrderedDict()


def cache_info() -> dict[str, int]:
    """Counters: ``traces`` and ``compiles`` of batch programs so far, cached ``entries``
    (at most ``maxsize`` = :data:`CACHE_SIZE`)."""
    return dict(_COUNTERS, entries=len(_CACHE), maxsize=CACHE_SIZE)


def _cache_get(key):
    """The cached program of ``key`` (marked most recently used), or None."""
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    return None


def _cache_put(key, value) -> None:
    _CACHE[key] = value
    _CACHE.move_to_end(key)
    while len(_CACHE) > CACHE_SIZE:
        _CACHE.popitem(last=False)


def _resolve_scenario(scenario, family, dtype) -> tuple[Scenario, DisturbanceFamily]:
    family = DisturbanceFamily() if family is None else family
    if not isinstance(family, DisturbanceFamily):
        raise TypeError(f"family must be a DisturbanceFamily, got {type(family).__name__}")
    base = cast(paper_scenario(dtype) if scenario is None else scenario, dtype)
    check_family(family, base)
    return base, family


def _pairs(seeds: np.ndarray, n_gains: int, mode: str) -> tuple[np.ndarray, np.ndarray]:
    if mode == "grid":
        return np.tile(seeds, n_gains), np.repeat(np.arange(n_gains), len(seeds))
    if mode == "zip":
        if len(seeds) != n_gains:
            raise ValueError(f"mode='zip' needs len(seeds) == gain sets, {len(seeds)} != {n_gains}")
        return seeds, np.arange(n_gains)
    raise ValueError(f"mode must be 'grid' or 'zip', got {mode!r}")


def _host_gains(params, gain_sets, dtype):
    """Gain sets as numpy leaves (G, ...) of ``dtype``, checked against ``params.gains``."""
    base = params.gains
    if gain_sets is None:
        gain_sets = jax.tree.map(lambda a: jnp.asarray(a)[None], base)
    if jax.tree.structure(gain_sets) != jax.tree.structure(base):
        raise ValueError("gain_sets must have the structure of params.gains")
    flat = jax.tree_util.tree_flatten_with_path(gain_sets)[0]
    n = np.shape(flat[0][1])[0] if np.ndim(flat[0][1]) else -1
    leaves = []
    for (path, g), b in zip(flat, jax.tree.leaves(base), strict=True):
        g = np.asarray(g, dtype)
        if g.shape != (n, *np.shape(b)):
            raise ValueError(
                f"gain_sets.{leaf_name(path)}: shape {g.shape}, want (G, *{np.shape(b)})"
            )
        leaves.append(g)
    return jax.tree.unflatten(jax.tree.structure(base), leaves)


def signature(*trees):
    """The part of a program cache key that the arguments give: each tree's structure and its
    leaves' shapes and dtypes (not their values)."""
    leaf = lambda a: (tuple(np.shape(a)), str(a.dtype))  # noqa: E731
    return tuple((jax.tree.structure(t), tuple(map(leaf, jax.tree.leaves(t)))) for t in trees)


def _program(controller, family, cfg, lanes):
    """Single-device program: ``lax.map`` over blocks of ``lanes`` pairs, each block one
    rollout in the lanes layout (every per-run quantity an (..., lanes) array). The family's
    numbers are compiled in as constants: with traced ranges the per-pair results changed in
    the last bit with the number of blocks of a chunk (measured), which would break the
    bit-identity over chunkings; :func:`~jaxquad.sim.batched.evaluate` traces them."""

    def block(seeds, gains, params, base):  # the public batched evaluation
        return evaluate_pairs(controller, params, base, seeds, gains, family=family, cfg=cfg)

    def local(seeds, gains, params, base):
        _COUNTERS["traces"] += 1
        n = seeds.shape[0]
        blocks = lambda a: a.reshape((n // lanes, lanes, *a.shape[1:]))  # noqa: E731
        xs = (blocks(seeds), jax.tree.map(blocks, gains))
        out = jax.lax.map(lambda b: block(*b, params, base), xs)
        return jax.tree.map(lambda a: a.reshape((n, *a.shape[2:])), out)

    return jax.jit(local)


def compile_per_device(key, make, args: dict) -> tuple[list, float]:
    """One compiled program per device of ``args`` (cached on ``(key, device)``): lowering in
    turn, XLA compiles in parallel threads. Returns the programs and the compile wall time.

    ``make()`` returns the jitted function (called only on a cache miss); ``args`` maps each
    device to its argument tuple, already placed on that device; ``key`` names everything
    static the program depends on, compared by value (with :func:`signature` of the
    arguments). Used by :func:`run` and by the report's Monte Carlo."""
    found = {d: _cache_get((key, d)) for d in args}
    todo = [(d, a) for d, a in args.items() if found[d] is None]
    t = time.perf_counter()
    if todo:
        fn = make()
        lowered = [fn.lower(*a) for _, a in todo]
        with ThreadPoolExecutor(len(lowered)) as pool:
            compiled = list(pool.map(lambda low: low.compile(), lowered))
        for (d, _), c in zip(todo, compiled, strict=True):
            found[d] = c
            _cache_put((key, d), c)
        _COUNTERS["compiles"] += len(todo)
    return [found[d] for d in args], (time.perf_counter() - t) if todo else 0.0


def _split(tree, sharding: NamedSharding) -> dict:
    """``device_put`` with ``sharding``, then each device's shard as its own pytree."""
    leaves, treedef = jax.tree.flatten(jax.device_put(tree, sharding))
    by_dev = [{s.device: s.data for s in leaf.addressable_shards} for leaf in leaves]
    devs = sharding.mesh.devices.ravel()
    return {d: jax.tree.unflatten(treedef, [m[d] for m in by_dev]) for d in devs}


def _evaluate(key, make, pair_seed, pair_gain, gains, fixed, devs, chunk, bar):
    """Run all chunks (one in flight while the previous is fetched); metrics (P, ...) and
    the compile and run wall times."""
    n_pairs, n_chunks = len(pair_seed), -(-len(pair_seed) // chunk)
    index = np.zeros(n_chunks * chunk, np.int64)
    index[:n_pairs] = np.arange(n_pairs)
    shard = NamedSharding(Mesh(np.asarray(devs), ("batch",)), P("batch"))

    def inputs(c):  # {device: (seeds, gains, params, base, ranges)} of chunk c
        sel = index[c * chunk : (c + 1) * chunk]
        g = jax.tree.map(lambda a: a[pair_gain[sel]], gains)
        return {d: (*sg, *fixed[d]) for d, sg in _split((pair_seed[sel], g), shard).items()}

    first = inputs(0)
    fns, compile_s = compile_per_device((*key, signature(*first[devs[0]])), make, first)
    outs, pending = [], []

    def collect():
        parts = [jax.tree.map(np.asarray, o)._asdict() for o in pending.pop(0)]
        outs.append({k: np.concatenate([o[k] for o in parts]) for k in parts[0]})
        bar.update(min(chunk, n_pairs - (len(outs) - 1) * chunk))

    t0 = time.perf_counter()
    for c in range(n_chunks):
        args = first if c == 0 else inputs(c)
        pending.append([fn(*args[d]) for fn, d in zip(fns, devs, strict=True)])
        if len(pending) > 1:
            collect()
    while pending:
        collect()
    run_s = time.perf_counter() - t0
    return {k: np.concatenate([o[k] for o in outs])[:n_pairs] for k in outs[0]}, compile_s, run_s


def _devices(devices) -> list:
    if devices is None:
        return jax.devices()
    return jax.devices()[:devices] if isinstance(devices, int) else list(devices)


def run(
    controller,
    params,
    gain_sets=None,
    seeds: Sequence[int] | np.ndarray = (0,),
    *,
    family: DisturbanceFamily | None = None,
    scenario: Scenario | None = None,
    cfg: SimConfig | None = None,
    mode: str = "grid",
    chunk_size: int | None = None,
    lanes: int | None = None,
    devices=None,
    progress: bool = True,
    dtype=jnp.float32,
    trajectories_for: Sequence[tuple[int, int]] = (),
) -> BatchResult:
    """Evaluate ``controller`` on every (seed, gain set) pair; one row per pair.

    Args:
      controller: a :class:`~jaxquad.control.core.Controller` (``ptcm()``, ``cmtc()``);
        controllers are compared by value, so ``ptcm()`` built again reuses the compiled
        programs.
      params: ``PTCMParams`` / ``CMTCParams`` (a NamedTuple with ``gains`` and ``design``).
      gain_sets: pytree like ``params.gains`` with a leading gain-set axis G
        (:func:`stack_gains`, :func:`grid_gains`); ``None``: ``params.gains`` alone.
      seeds: integer seeds, ``0 <= seed < 2**31``; seed k draws ``jax.random.key(k)``.
      family: the :class:`DisturbanceFamily` drawn around ``scenario`` (default
        ``DisturbanceFamily()``; ``DisturbanceFamily(deterministic=True)`` runs ``scenario``
        itself for every seed). Its numbers are compiled in as constants and key the
        program cache (see :func:`_program`): new ranges or amplitudes compile a new
        program; :func:`jaxquad.evaluate` traces them instead.
      scenario: the base :class:`Scenario` (default :func:`paper_scenario` of ``dtype``).
      cfg: rollout configuration (default ``SimConfig()``); the batch always runs
        metrics-only (``decimate=0``); ``cfg.decimate > 0`` sets the decimation of the
        ``trajectories_for`` re-runs.
      mode: ``"grid"`` (G x len(seeds) rows, gain set outermost) or ``"zip"`` (seed i with
        gain set i).
      chunk_size: pairs per dispatched chunk, rounded up to a multiple of
        ``lanes * n_devices`` (default :data:`DEFAULT_CHUNK`, capped at the padded batch).
      lanes: pairs per device per block, the lane width of one rollout (default: the
        smaller of :data:`DEFAULT_LANES` and the pairs per device, at least 2); speed and
        memory depend on it, the numerics do not. At least 2: XLA:CPU compiles a width of
        1 as a scalar program, whose last bits differ (measured: 2e-6 relative in a mean
        square), so a single run is padded to two lanes.
      devices: ``None`` (all of ``jax.devices()``), a count, or a list of devices.
      progress: show a tqdm bar over pairs.
      dtype: ``jnp.float32`` or ``jnp.float64`` (needs ``jax_enable_x64``).
      trajectories_for: ``(seed, gain_index)`` pairs re-run unbatched with ``cfg.decimate``
        (the same arithmetic as their lane; equal to it up to rounding, bit for bit on the
        machine the tests ran on).
    """
    cfg = SimConfig() if cfg is None else cfg
    dtype, seeds = _check_dtype_seeds(dtype, seeds)
    if trajectories_for and cfg.decimate <= 0:
        raise ValueError("trajectories_for needs cfg.decimate > 0 (the trajectory sampling)")
    base, family = _resolve_scenario(scenario, family, dtype)
    params = cast(params, dtype)
    gains = _host_gains(params, gain_sets, dtype)
    pair_seed, pair_gain = _pairs(seeds.astype(np.int32), jax.tree.leaves(gains)[0].shape[0], mode)

    devs = _devices(devices)
    platform = devs[0].platform
    if lanes is None:  # the widest block the batch fills (the numerics do not depend on it)
        cap = DEFAULT_LANES.get(platform, DEFAULT_LANES["gpu"])
        lanes = max(2, min(cap, -(-len(pair_seed) // len(devs))))
    lanes = int(lanes)
    if lanes < 2:
        raise ValueError(f"lanes must be >= 2 (a width of 1 rounds differently), got {lanes}")
    unit = lanes * len(devs)
    chunk = int(chunk_size or DEFAULT_CHUNK.get(platform, DEFAULT_CHUNK["gpu"]))
    chunk = -(-min(chunk, len(pair_seed)) // unit) * unit
    cfg_b = cfg._replace(decimate=0)
    fixed = _split((params, base), NamedSharding(Mesh(np.asarray(devs), ("batch",)), P()))
    key = (controller, family, cfg_b, lanes, chunk // len(devs))
    make = lambda: _program(controller, family, cfg_b, lanes)  # noqa: E731
    with tqdm(total=len(pair_seed), unit="run", desc=controller.name, disable=not progress) as bar:
        metrics, compile_s, run_s = _evaluate(
            key, make, pair_seed, pair_gain, gains, fixed, devs, chunk, bar
        )
    cols, gain_columns = columns(gains, pair_seed, pair_gain, metrics, cfg_b.windows)
    cfg_t = cfg_b._replace(decimate=cfg.decimate)
    trajs = {
        (int(s), int(j)): _trajectory(controller, family, cfg_t, params, base, gains, s, j)
        for s, j in trajectories_for
    }
    steps = len(pair_seed) * cfg_b.n_steps
    info = dict(
        controller=controller.name,
        mode=mode,
        dtype=dtype.name,
        platform=platform,
        n_devices=len(devs),
        lanes=lanes,
        chunk_size=chunk,
        n_chunks=-(-len(pair_seed) // chunk),
        compile_s=compile_s,
        run_s=run_s,
        env_steps=steps,
        env_steps_per_s=steps / run_s,
    )
    return BatchResult(cols, gain_columns, Metrics(**metrics), trajs, info)


def trajectories(
    controller,
    params,
    seeds: Sequence[int] | np.ndarray,
    gain_sets=None,
    *,
    gain_index: int = 0,
    family: DisturbanceFamily | None = None,
    scenario: Scenario | None = None,
    cfg: SimConfig | None = None,
    dtype=jnp.float32,
) -> dict[str, np.ndarray]:
    """Decimated trajectories of gain set ``gain_index`` on each of ``seeds``, stacked with a
    leading seed axis (``t`` (S, T), ``X`` (S, T, 12), ``e`` (S, T, 6), ``u`` (S, T, 4), ...).

    The same unbatched program, and so the same numbers, as ``run(...,
    trajectories_for=[(seed, gain_index), ...])`` with the same arguments (compiled once per
    controller, family structure and ``cfg``; new seeds or gains reuse it). ``cfg.decimate``
    must be > 0. For worst cases or envelopes picked from a :func:`run` table.
    """
    cfg = SimConfig(decimate=10) if cfg is None else cfg
    if cfg.decimate <= 0:
        raise ValueError("trajectories needs cfg.decimate > 0 (the trajectory sampling)")
    dtype, seeds = _check_dtype_seeds(dtype, seeds)
    base, family = _resolve_scenario(scenario, family, dtype)
    params = cast(params, dtype)
    gains = _host_gains(params, gain_sets, dtype)
    runs = [
        _trajectory(controller, family, cfg, params, base, gains, int(s), int(gain_index))._asdict()
        for s in seeds
    ]
    return {k: np.stack([r[k] for r in runs]) for k in runs[0]}


def _check_dtype_seeds(dtype, seeds) -> tuple[np.dtype, np.ndarray]:
    """The checked ``(dtype, seeds)`` of :func:`run` and :func:`trajectories`: float32 or
    float64 (x64 on), a non-empty flat integer array with ``0 <= seed < 2**31``."""
    dtype = np.dtype(dtype)
    if dtype not in (np.float32, np.float64):
        raise ValueError(f"dtype must be float32 or float64, got {dtype}")
    if dtype == np.float64 and not jax.config.jax_enable_x64:
        raise ValueError("dtype=float64 needs jax_enable_x64 (JAX_ENABLE_X64=1 or jax.config)")
    seeds = np.asarray(seeds).reshape(-1)
    if seeds.size == 0 or not np.issubdtype(seeds.dtype, np.integer):
        raise ValueError("seeds must be a non-empty sequence of integers")
    if seeds.min() < 0 or seeds.max() >= 2**31:
        raise ValueError("seeds must satisfy 0 <= seed < 2**31")
    return dtype, seeds


def _trajectory(controller, family, cfg, params, base, gains, seed, j):
    """One unbatched decimated re-run of (seed, gain set j); dict of numpy arrays."""
    n = jax.tree.leaves(gains)[0].shape[0]
    if not 0 <= j < n:
        raise ValueError(f"trajectories_for: gain_index {j} outside [0, {n})")
    key = ("trajectory", controller, family.structure, cfg, signature(params, base))
    fn = _cache_get(key)
    if fn is None:
        structure = family.structure

        def one(seed, g, params, base, ranges):
            sc = sample_scenario(jax.random.key(seed), base, structure, ranges)
            return rollout(controller, params._replace(gains=g), sc, cfg)[1]

        fn = jax.jit(one)
        _cache_put(key, fn)
    g = jax.tree.map(lambda a: a[j], gains)
    return jax.tree.map(
        np.asarray, fn(np.int32(seed), g, params, base, family.ranges(base.x0.dtype))
    )
