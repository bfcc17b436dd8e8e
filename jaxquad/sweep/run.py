"""Chunked execution: plan the chunks, run the missing ones, write each atomically.

A chunk is ``chunk`` consecutive points of one controller (the last one padded with copies
of its last point, so every chunk has one shape and one compiled program) times every seed:
one :func:`jaxquad.evaluate` call of ``chunk`` gain sets x S seeds. Chunk ``c`` covers
controller ``c // n_point_chunks``. Its file ``chunks/chunk_<c>.npz`` is written to a
temporary name and renamed (``os.replace``), so a chunk is on disk whole or not at all;
``--resume`` runs only the missing ones. Pair results do not depend on the batch they are
evaluated in, so any split (resume, ``--shard``, processes) gives the same numbers, bit for
bit. ``JAXQUAD_SWEEP_CHUNK_PAUSE`` (seconds) sleeps after every chunk write: a test hook
that lets a test kill a run between chunks.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
from tqdm.auto import tqdm

import jaxquad as jq
from jaxquad.files import atomic_savez
from jaxquad.sweep.sets import make_base, point_sets
from jaxquad.sweep.space import target

__all__ = ["Plan", "plan", "select", "chunk_path", "run_chunks", "read_chunk", "DEFAULT_RUNS"]

#: runs (points x seeds) per chunk when ``chunk`` is not given
DEFAULT_RUNS = 2048
_PROGRAMS: dict = {}


class Plan(NamedTuple):
    controllers: tuple[str, ...]
    n_points: int
    chunk: int  # points per chunk
    n_seeds: int

    @property
    def per_controller(self) -> int:
        return -(-self.n_points // self.chunk)

    @property
    def n_chunks(self) -> int:
        return len(self.controllers) * self.per_controller

    def chunk_points(self, c: int) -> tuple[str, np.ndarray]:
        """Controller and point indices of chunk ``c``."""
        k, i = divmod(c, self.per_controller)
        return self.controllers[k], np.arange(
            i * self.chunk, min((i + 1) * self.chunk, self.n_points)
        )


def plan(cfg, n_points: int) -> Plan:
    chunk = cfg.chunk or max(1, DEFAULT_RUNS // cfg.seeds.count)
    return Plan(tuple(cfg.controllers), n_points, min(chunk, n_points), cfg.seeds.count)


def select(p: Plan, shard=(0, 1), process=(0, 1)) -> list[int]:
    """Chunks of shard ``i/n`` (round-robin), then of process ``j`` of ``m`` among those."""
    mine = [c for c in range(p.n_chunks) if c % shard[1] == shard[0]]
    return mine[process[0] :: process[1]]


def chunk_path(out: Path, c: int) -> Path:
    return Path(out) / "chunks" / f"chunk_{c:05d}.npz"


def read_chunk(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _program(base, cfg: jq.SimConfig, args):
    """The compiled evaluation of one chunk (cached by value: controller, family structure,
    SimConfig, shapes); returns ``(executable, compile seconds)``."""
    leaf = lambda a: (np.shape(a), str(np.asarray(a).dtype))  # noqa: E731
    key = (base.controller, base.family.structure, cfg, jax.tree.structure(args))
    key += (tuple(map(leaf, jax.tree.leaves(args))),)
    if key in _PROGRAMS:
        return _PROGRAMS[key], 0.0
    ctrl, fam = base.controller, base.family

    def chunk(params, scenario, seeds, gains, designs, ranges, scenarios):
        return jq.evaluate(
            ctrl, params, scenario, seeds, gains, designs, ranges, scenarios, family=fam, cfg=cfg
        )

    t = time.perf_counter()
    exe = jax.jit(chunk).lower(*args).compile()
    _PROGRAMS[key] = exe
    return exe, time.perf_counter() - t


def run_chunks(cfg, base_cfg, space, out: Path, ids, fingerprint: str, progress=True) -> dict:
    """Run the chunks ``ids`` that have no file in ``out/chunks`` yet; returns timings
    (``compile_s``, ``run_s``, ``env_steps``, ``chunks_run``, ``chunks_skipped``)."""
    p = plan(cfg, len(space.values))
    sim = cfg.sim_config()
    family = cfg.disturbance_family()
    seeds = np.asarray(cfg.seed_list, np.int32)
    todo = [c for c in ids if not chunk_path(out, c).exists()]
    (Path(out) / "chunks").mkdir(parents=True, exist_ok=True)
    stats = dict(compile_s=0.0, run_s=0.0, env_steps=0, chunks_run=0)
    stats["chunks_skipped"] = len(ids) - len(todo)
    bases, pending = {}, []
    steps_per_run = sim.n_steps

    def collect():
        c, name, idx, m = pending.pop(0)
        m = jax.tree.map(lambda a: np.asarray(a)[: len(idx)], m)
        data = {f"m_{k}": v for k, v in m._asdict().items()}
        data.update(controller=np.asarray(name), points=idx, seeds=seeds)
        data["fingerprint"] = np.asarray(fingerprint)
        atomic_savez(chunk_path(out, c), **data)
        stats["env_steps"] += len(idx) * len(seeds) * steps_per_run
        stats["chunks_run"] += 1
        stats["run_s"] = time.perf_counter() - start
        bar.update(len(idx) * len(seeds))
        rate = stats["env_steps"] / max(stats["run_s"], 1e-9)
        bar.set_postfix_str(f"{rate:.3g} env-steps/s", refresh=False)
        pause = float(os.environ.get("JAXQUAD_SWEEP_CHUNK_PAUSE", "0") or 0)
        if pause:
            time.sleep(pause)

    def inputs(c):
        name, idx = p.chunk_points(c)
        if name not in bases:
            b = make_base(name, base_cfg, family)
            targets = [target(q.name, cfg.controllers, "parameters") for q in cfg.parameters]
            bases[name] = (b, targets, [q.mode for q in cfg.parameters])
        b, targets, modes = bases[name]
        rows = space.values[np.concatenate([idx, np.full(p.chunk - len(idx), idx[-1])])]
        args = (b.params, b.scenario, seeds, *point_sets(b, targets, modes, rows))
        return name, idx, args, b

    first = {}  # compile every controller's program before the clock and the bar start
    for c in todo:
        name = p.chunk_points(c)[0]
        if name not in first:
            first[name] = inputs(c)
            stats["compile_s"] += _program(first[name][3], sim, first[name][2])[1]
    runs = sum(len(p.chunk_points(c)[1]) for c in todo) * len(seeds)
    bar = tqdm(  # after the compile: its ETA and rate are the run's
        total=runs,
        unit="run",
        desc="sweep",
        file=sys.stderr,
        disable=not progress,
        dynamic_ncols=True,
    )
    start = time.perf_counter()
    for c in todo:
        name, idx, args, b = inputs(c)
        exe = _program(b, sim, args)[0]
        pending.append((c, name, idx, exe(*args)))
        if len(pending) > 1:
            collect()
    while pending:
        collect()
    bar.close()
    return stats
