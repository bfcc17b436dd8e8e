"""Chunked execution: plan the chunks, run the missing ones, write each atomically.

A chunk is ``chunk`` consecutive points of one controller (the last one padded with copies
of its last point, so every chunk has one shape and one compiled program) times every seed:
one :func:`jaxquad.evaluate` call of ``chunk`` gain sets x S seeds. Chunk ``c`` covers
controller ``c // n_point_chunks``. Its file ``chunks/chunk_<c>.npz`` is written atomically
(:func:`jaxquad.jobs.write_chunk`), so a chunk is on disk whole or not at all; ``--resume``
runs only the missing ones, on the one chunk runner (:func:`jaxquad.jobs.run_chunks`: a
worker thread per device, one program for all of them on CPU). Pair results do not depend
on the batch they are evaluated in, so any split (resume, ``--shard``, processes) gives the
same numbers, bit for bit. ``JAXQUAD_SWEEP_CHUNK_PAUSE`` (seconds) sleeps after every chunk
write: a test hook that lets a test kill a run between chunks.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from jaxquad.batch.engine import compile_per_device, signature
from jaxquad.jobs.chunks import missing, workers
from jaxquad.jobs.chunks import run_chunks as run_chunks_
from jaxquad.sim.batched import evaluate
from jaxquad.sim.closed_loop import SimConfig
from jaxquad.sweep.sets import make_base, point_sets
from jaxquad.sweep.space import target

__all__ = ["Plan", "plan", "select", "run_chunks", "DEFAULT_RUNS"]

#: runs (points x seeds) per chunk when ``chunk`` is not given
DEFAULT_RUNS = 2048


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


def _program(base, cfg: SimConfig, args, devs) -> tuple[dict, float]:
    """The compiled evaluation of one chunk per device of ``devs`` (the batch engine's
    bounded cache, by value: controller, family structure, SimConfig, shapes); returns
    ``({device: executable}, compile seconds)``."""
    ctrl, fam = base.controller, base.family

    def make():
        def chunk(params, scenario, seeds, gains, designs, ranges, scenarios):
            return evaluate(
                ctrl, params, scenario, seeds, gains, designs, ranges, scenarios, family=fam,
                cfg=cfg,
            )  # fmt: skip

        return jax.jit(chunk)

    key = ("sweep", ctrl, fam.structure, cfg, signature(*args))
    placed = {d: jax.device_put(args, d) for d in devs}
    fns, t = compile_per_device(key, make, placed)
    return dict(zip(devs, fns, strict=True)), t


def run_chunks(cfg, base_cfg, space, out: Path, ids, fingerprint: str, progress=True) -> dict:
    """Run the chunks ``ids`` that have no file in ``out/chunks`` yet on the one chunk
    runner (:func:`jaxquad.jobs.run_chunks`); returns timings (``compile_s``, ``run_s``,
    ``env_steps``, ``chunks_run``, ``chunks_skipped``)."""
    p = plan(cfg, len(space.values))
    sim = cfg.sim_config()
    family = cfg.disturbance_family()
    seeds = np.asarray(cfg.seed_list, np.int32)
    todo = missing(out, ids)
    slots = workers(jax.local_devices())
    devs = list(dict.fromkeys(slots))
    bases = {}

    def inputs(c):
        name, idx = p.chunk_points(c)
        if name not in bases:
            b = make_base(name, base_cfg, family, cfg.sim.dt)
            targets = [
                target(q.name, cfg.controllers, "parameters", q.tables) for q in cfg.parameters
            ]
            bases[name] = (b, targets, [q.mode for q in cfg.parameters])
        b, targets, modes = bases[name]
        rows = space.values[np.concatenate([idx, np.full(p.chunk - len(idx), idx[-1])])]
        args = (b.params, b.scenario, seeds, *point_sets(b, targets, modes, rows))
        return name, idx, args, b

    exes, compile_s = {}, 0.0
    for c in todo:  # compile every controller's program before the clock and the bar start
        if p.chunk_points(c)[0] not in exes:
            name, _, args, b = inputs(c)
            exes[name], t = _program(b, sim, args, devs)
            compile_s += t

    def call(c: int, d) -> dict:
        name, idx, args, _ = inputs(c)
        m = exes[name][d](*jax.device_put(args, d))
        data = {f"m_{k}": np.asarray(v)[: len(idx)] for k, v in m._asdict().items()}
        data.update(controller=np.asarray(name), points=idx, seeds=seeds)
        return data

    stats = run_chunks_(
        out, todo, call, fingerprint=fingerprint, slots=slots,
        runs=lambda c: len(p.chunk_points(c)[1]) * len(seeds), steps_per_run=sim.n_steps,
        desc="sweep", pause_env="JAXQUAD_SWEEP_CHUNK_PAUSE", progress=progress,
        compile_s=compile_s, skipped=len(ids) - len(todo),
    )  # fmt: skip
    return stats
