"""The Monte Carlo of ``jaxquad report``: every seed of the disturbance family, in chunks
written atomically (the unit of ``--resume``), then the worst seeds re-simulated.

A chunk is ``chunk`` consecutive seeds of one controller (chunk ``c`` is controller
``c // per_controller``; the last chunk of a controller is padded with copies of its last
seed, so every chunk has one shape and one compiled program, and the padding is dropped).
One chunk is one call of the public batched evaluation
(:func:`~jaxquad.sim.batched.evaluate_pairs`): all its seeds as the lanes of *one* rollout,
the family's numbers compiled in as constants (as :func:`jaxquad.batch.run` does), which
returns the in-scan metrics over the windows and the tracking errors ``e`` (6 axes)
decimated to ``report.envelope_hz`` -- the only trajectory kept of every seed (the rest of
the decimated record is dropped by XLA). Chunks run on the one chunk runner,
:func:`jaxquad.jobs.run_chunks` (one worker thread per device; on CPU all workers call one
program compiled for the first host device, elsewhere each device has its own, compiled
in parallel and cached by :func:`jaxquad.batch.compile_per_device`). No operation mixes
lanes, so a seed's numbers do not depend on the chunk it ran in: resuming, or another chunk
size, gives the same numbers bit for bit (tested).

Files: ``DIR/chunks/chunk_<c>.npz`` (``m_<metric>``, ``e``, ``seeds``, ``controller``,
``fingerprint``), via :func:`jaxquad.jobs.write_chunk`.
``JAXQUAD_REPORT_CHUNK_PAUSE`` (seconds) sleeps after every chunk write (a test hook).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxquad.api import make
from jaxquad.batch.engine import compile_per_device, signature
from jaxquad.jobs.chunks import chunk_path, missing, read_chunk, workers
from jaxquad.jobs.chunks import run_chunks as run_chunks_
from jaxquad.plant.disturbance import disturbances, true_params
from jaxquad.plant.family import sample_scenario
from jaxquad.sim.batched import evaluate_pairs

__all__ = [
    "Plan", "plan", "run_chunks", "collect", "worst_program", "worst_runs",
    "worst_seeds", "position_rms",
]  # fmt: skip


class Plan(NamedTuple):
    controllers: tuple[str, ...]
    seeds: np.ndarray  # (S,) int32
    chunk: int  # seeds per chunk

    @property
    def per_controller(self) -> int:
        return -(-len(self.seeds) // self.chunk)

    @property
    def n_chunks(self) -> int:
        return len(self.controllers) * self.per_controller

    def chunk_seeds(self, c: int) -> tuple[str, np.ndarray]:
        """Controller and (unpadded) seeds of chunk ``c``."""
        k, i = divmod(c, self.per_controller)
        return self.controllers[k], self.seeds[i * self.chunk : (i + 1) * self.chunk]


def plan(cfg) -> Plan:
    seeds = np.asarray(cfg.seed_list, np.int32)
    return Plan(tuple(cfg.controllers), seeds, min(cfg.chunk, len(seeds)))


def _program(controller, family, sim, fields: tuple[str, ...]):
    """Jitted :func:`_batch`."""
    return jax.jit(_batch(controller, family, sim, fields))


def _batch(controller, family, sim, fields: tuple[str, ...]):
    """Metrics and the trajectory ``fields`` of a batch of seeds (every lane the base
    gains): one rollout in the lanes layout."""

    def fn(seeds, params, base):
        n = seeds.shape[0]
        gains = jax.tree.map(lambda a: jnp.broadcast_to(a, (n, *a.shape)), params.gains)
        m, traj = evaluate_pairs(
            controller, params, base, seeds, gains, family=family, cfg=sim, trajectory=True
        )
        return m, {f: traj[f] for f in fields}

    return fn


def run_chunks(cfg, base_cfg, out: Path, fingerprint: str, progress: bool = True) -> dict:
    """Run the chunks with no file in ``out/chunks`` yet (:func:`jaxquad.jobs.run_chunks`);
    returns timings (``compile_s``, ``run_s``, ``env_steps``, ``env_steps_per_s``,
    ``chunks_run``, ``chunks_skipped``)."""
    p, sim, family = plan(cfg), cfg.sim_config(), cfg.disturbance_family()
    todo = missing(out, range(p.n_chunks))
    slots = workers(jax.devices())
    devs = list(dict.fromkeys(slots))
    exes, fixed, compile_s = {}, {}, 0.0
    for name in dict.fromkeys(p.chunk_seeds(c)[0] for c in todo):  # compile before the clock
        ctrl, params, scenario = make(name, config=base_cfg)
        fixed[name] = {d: jax.device_put((params, scenario), d) for d in devs}
        pad = jax.device_put(np.zeros(p.chunk, np.int32), devs[0])
        args = {d: (jax.device_put(pad, d), *fixed[name][d]) for d in devs}
        key = ("report", ctrl, family, sim, signature(*args[devs[0]]))
        fns, t = compile_per_device(key, lambda c=ctrl: _program(c, family, sim, ("e",)), args)
        exes[name] = dict(zip(devs, fns, strict=True))
        compile_s += t

    def call(c: int, d) -> dict:  # chunk c on device d: metrics and the tracking errors
        name, seeds = p.chunk_seeds(c)
        padded = np.concatenate([seeds, np.full(p.chunk - len(seeds), seeds[-1], np.int32)])
        m, traj = exes[name][d](jax.device_put(padded, d), *fixed[name][d])
        n = len(seeds)
        data = {f"m_{k}": np.asarray(v)[:n] for k, v in m._asdict().items()}
        data.update(e=np.asarray(traj["e"])[:n], seeds=seeds, controller=np.asarray(name))
        return data

    stats = run_chunks_(
        out, todo, call, fingerprint=fingerprint, slots=slots,
        runs=lambda c: len(p.chunk_seeds(c)[1]), steps_per_run=sim.n_steps, desc="report",
        pause_env="JAXQUAD_REPORT_CHUNK_PAUSE", progress=progress, compile_s=compile_s,
        skipped=p.n_chunks - len(todo),
    )  # fmt: skip
    return stats


def collect(cfg, out: Path) -> dict:
    """The chunk files as ``{controller: {"seeds": (S,), "metrics": {name: (S, ...)},
    "e": (S, T, 6), "t": (T,)}}`` in seed order."""
    p, sim = plan(cfg), cfg.sim_config()
    res = {}
    for k, name in enumerate(p.controllers):
        parts = [
            read_chunk(chunk_path(out, k * p.per_controller + i)) for i in range(p.per_controller)
        ]
        cat = lambda key, parts=parts: np.concatenate([z[key] for z in parts])  # noqa: E731
        metrics = {f[2:]: cat(f) for f in parts[0] if f.startswith("m_")}
        e = cat("e")
        res[name] = dict(
            seeds=cat("seeds").astype(np.int64),
            metrics=metrics,
            e=e,
            t=np.arange(e.shape[1]) * sim.decimate * sim.dt,
        )
    return res


def position_rms(metrics: dict) -> np.ndarray:
    """``sqrt(ms_z + ms_x + ms_y)`` per seed and window (S, W): the 3-D position RMS."""
    ms = metrics["ms"]
    return np.sqrt(ms[..., 0] + ms[..., 4] + ms[..., 5])


def worst_seeds(res: dict, k: int) -> list[int]:
    """The ``k`` worst seeds of one controller: diverged first (earliest first), then the
    largest position RMS over the last window."""
    m = res["metrics"]
    rms = position_rms(m)[:, -1]
    order = np.lexsort((-rms, np.where(m["diverged"], m["t_diverged"], np.inf)))
    return [int(res["seeds"][i]) for i in order[:k]]


def worst_program(cfg, base_cfg, name: str, k: int):
    """The compiled re-simulation of ``k`` seeds of controller ``name`` (see
    :func:`worst_runs`): ``fn(seeds (k,) int32, params, scenario) -> (metrics, traj, d, m)``.

    It depends on the seeds only through their count, so :func:`jaxquad.report.study.run`
    compiles it while the Monte Carlo's own programs compile, before the worst seeds are
    known (measured: 19 s of a PTCM report's critical path, tracing and XLA compile)."""
    family = cfg.disturbance_family()
    sim = cfg.sim_config()._replace(decimate=cfg.decimation(cfg.report.worst_hz))
    ctrl, params, scenario = make(name, config=base_cfg)
    batch = _batch(ctrl, family, sim, ("t", "X", "u", "e"))

    def realisation(seed, t, X, base):
        sc = sample_scenario(jax.random.key(seed), base, family)
        d = jax.vmap(lambda ti, xi: disturbances(sc.disturbance, ti, xi))(t, X)
        mass = jax.vmap(lambda ti: true_params(sc.plant, sc.variation, ti).m)(t)
        return d, mass

    def fn(seeds, params, base):  # one program: the re-run and the realisations
        m, traj = batch(seeds, params, base)
        d, mass = jax.vmap(realisation, (0, None, 0, None))(seeds, traj["t"], traj["X"], base)
        return m, traj, d, mass

    return jax.jit(fn).lower(np.zeros(k, np.int32), params, scenario).compile()


def worst_runs(cfg, base_cfg, name: str, seeds: list[int], program=None) -> dict:
    """Re-simulate ``seeds`` of controller ``name`` (one batch) at ``report.worst_hz``:
    ``t`` (T,), ``X`` (k, T, 12), ``u`` (k, T, 4), ``e`` (k, T, 6),
    the disturbance realisation ``d`` (k, T, 6) (d1..d6 of Section 5 along the trajectory)
    and the true mass ``m`` (k, T), and the re-run metrics. ``program``: the
    :func:`worst_program` of ``len(seeds)`` seeds, if already compiled."""
    if not seeds:
        return {}
    if program is None:
        program = worst_program(cfg, base_cfg, name, len(seeds))
    _, params, scenario = make(name, config=base_cfg)
    s = np.asarray(seeds, np.int32)
    m, traj, d, mass = jax.tree.map(np.asarray, program(s, params, scenario))
    t = traj["t"]
    return dict(
        seeds=list(seeds),
        t=t,
        X=traj["X"],
        u=traj["u"],
        e=traj["e"],
        d=np.asarray(d),
        m=np.asarray(mass),
        metrics=m._asdict(),
    )
