"""The Monte Carlo of ``jaxquad report``: every seed of the disturbance family, in chunks
written atomically (the unit of ``--resume``), then the worst seeds re-simulated.

A chunk is ``chunk`` consecutive seeds of one controller (chunk ``c`` is controller
``c // per_controller``; the last chunk of a controller is padded with copies of its last
seed, so every chunk has one shape and one compiled program, and the padding is dropped).
A report of G gain sets of one controller (``[[sets]]``, ``--gains A --gains B``) runs
every chunk's seeds for all G sets in the same rollout: G x ``chunk`` lanes, set-major
(lane ``g * chunk + i`` is set ``g``, seed ``i``), the sets' gains a traced (G, ...)
argument, so the sets share one compiled program and every set sees the same seeds.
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
``fingerprint``; with gain sets also ``sets``, the labels, and a leading set axis G on
``m_<metric>`` and ``e``), via :func:`jaxquad.jobs.write_chunk`.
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
from jaxquad.report.sets import entries
from jaxquad.sim.batched import evaluate_pairs

__all__ = [
    "Plan", "plan", "run_chunks", "collect", "worst_program", "worst_runs",
    "worst_seeds", "position_rms",
]  # fmt: skip


class Plan(NamedTuple):
    controllers: tuple[str, ...]
    seeds: np.ndarray  # (S,) int32
    chunk: int  # seeds per chunk
    sets: tuple[str, ...] = ()  # the gain sets' labels (all in every chunk), or none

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
    sets = tuple(s.label for s in cfg.sets)
    return Plan(tuple(cfg.controllers), seeds, min(cfg.chunk, len(seeds)), sets)


def gain_sets(cfg, base_cfg):
    """The sets' ``(gains, designs)`` stacked, leaves (G, ...); ``designs`` None when every
    set flies the base's design (None without ``[[sets]]``)."""
    if not cfg.sets:
        return None
    ents = entries(cfg, base_cfg)
    params = [make(e.controller, config=e.config)[1] for e in ents]
    stack = lambda trees: jax.tree.map(lambda *a: np.stack(a), *trees)  # noqa: E731
    same = all(s.design is None for s in cfg.sets)  # (resolve_sets: None is the base's)
    return stack([p.gains for p in params]), None if same else stack([p.design for p in params])


def _program(controller, family, sim, fields: tuple[str, ...]):
    """Jitted :func:`_batch`."""
    return jax.jit(_batch(controller, family, sim, fields))


def _batch(controller, family, sim, fields: tuple[str, ...]):
    """Metrics and the trajectory ``fields`` of a batch of seeds: one rollout in the lanes
    layout. ``fn(seeds, params, base)``: every lane the base gains; ``fn(seeds, params,
    base, sets)`` with ``sets`` (gains, designs or None) of leaves (G, ...)
    (:func:`gain_sets`) and L = G n seeds: lane ``j`` runs set ``j // n`` (set-major)."""

    def fn(seeds, params, base, sets=None):
        n, designs = seeds.shape[0], None
        if sets is None:
            gains = jax.tree.map(lambda a: jnp.broadcast_to(a, (n, *a.shape)), params.gains)
        else:
            per = n // jax.tree.leaves(sets[0])[0].shape[0]
            gains, designs = jax.tree.map(lambda a: jnp.repeat(a, per, axis=0), sets)
        m, traj = evaluate_pairs(
            controller, params, base, seeds, gains, designs, family=family, cfg=sim,
            trajectory=True,
        )  # fmt: skip
        return m, {f: traj[f] for f in fields}

    return fn


def run_chunks(cfg, base_cfg, out: Path, fingerprint: str, progress: bool = True) -> dict:
    """Run the chunks with no file in ``out/chunks`` yet (:func:`jaxquad.jobs.run_chunks`);
    returns timings (``compile_s``, ``run_s``, ``env_steps``, ``env_steps_per_s``,
    ``chunks_run``, ``chunks_skipped``). With gain sets, ``env_steps`` counts every set's
    runs (G x seeds x steps)."""
    p, sim, family = plan(cfg), cfg.sim_config(), cfg.disturbance_family()
    todo = missing(out, range(p.n_chunks))
    slots = workers(jax.devices())
    devs = list(dict.fromkeys(slots))
    sets = gain_sets(cfg, base_cfg)
    G = max(len(p.sets), 1)
    exes, fixed, compile_s = {}, {}, 0.0
    for name in dict.fromkeys(p.chunk_seeds(c)[0] for c in todo):  # compile before the clock
        ctrl, params, scenario = make(name, config=base_cfg)
        extra = () if sets is None else (sets,)
        fixed[name] = {d: jax.device_put((params, scenario, *extra), d) for d in devs}
        pad = jax.device_put(np.zeros(G * p.chunk, np.int32), devs[0])
        args = {d: (jax.device_put(pad, d), *fixed[name][d]) for d in devs}
        key = ("report", ctrl, family, sim, signature(*args[devs[0]]))
        fns, t = compile_per_device(key, lambda c=ctrl: _program(c, family, sim, ("e",)), args)
        exes[name] = dict(zip(devs, fns, strict=True))
        compile_s += t

    def call(c: int, d) -> dict:  # chunk c on device d: metrics and the tracking errors
        name, seeds = p.chunk_seeds(c)
        padded = np.concatenate([seeds, np.full(p.chunk - len(seeds), seeds[-1], np.int32)])
        m, traj = exes[name][d](jax.device_put(np.tile(padded, G), d), *fixed[name][d])
        n = len(seeds)
        if not p.sets:
            data = {f"m_{k}": np.asarray(v)[:n] for k, v in m._asdict().items()}
            data.update(e=np.asarray(traj["e"])[:n], seeds=seeds, controller=np.asarray(name))
            return data
        split = lambda a: np.asarray(a).reshape(G, p.chunk, *a.shape[1:])[:, :n]  # noqa: E731
        data = {f"m_{k}": split(v) for k, v in m._asdict().items()}
        data.update(e=split(traj["e"]), seeds=seeds, controller=np.asarray(name))
        data["sets"] = np.asarray(p.sets)
        return data

    stats = run_chunks_(
        out, todo, call, fingerprint=fingerprint, slots=slots,
        runs=lambda c: G * len(p.chunk_seeds(c)[1]), steps_per_run=sim.n_steps, desc="report",
        pause_env="JAXQUAD_REPORT_CHUNK_PAUSE", progress=progress, compile_s=compile_s,
        skipped=p.n_chunks - len(todo),
    )  # fmt: skip
    return stats


def collect(cfg, out: Path) -> dict:
    """The chunk files as ``{label: {"controller": name, "seeds": (S,), "metrics": {name:
    (S, ...)}, "e": (S, T, 6), "t": (T,)}}`` in seed order, one entry per compared set
    (:func:`jaxquad.report.sets.entries`: the gain sets, or the controllers) in page
    order."""
    p, sim = plan(cfg), cfg.sim_config()
    res = {}
    for k, name in enumerate(p.controllers):
        parts = [
            read_chunk(chunk_path(out, k * p.per_controller + i)) for i in range(p.per_controller)
        ]
        for g, label in enumerate(p.sets or (name,)):

            def cat(key, parts=parts, g=g):
                return np.concatenate([z[key][g] if p.sets else z[key] for z in parts])

            metrics = {f[2:]: cat(f) for f in parts[0] if f.startswith("m_")}
            e = cat("e")
            res[label] = dict(
                controller=name,
                seeds=np.concatenate([z["seeds"] for z in parts]).astype(np.int64),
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
    :func:`worst_runs`): ``fn(seeds (k,) int32, params, scenario) -> (metrics, traj, d, m)``;
    with gain sets, of ``k`` seeds of each of the G sets in one rollout: ``fn(seeds (G k,),
    params, scenario, sets)``.

    It depends on the seeds only through their count, so :func:`jaxquad.report.study.run`
    compiles it while the Monte Carlo's own programs compile, before the worst seeds are
    known (measured: 19 s of a PTCM report's critical path, tracing and XLA compile)."""
    family = cfg.disturbance_family()
    sim = cfg.sim_config()._replace(decimate=cfg.decimation(cfg.report.worst_hz))
    ctrl, params, scenario = make(name, config=base_cfg)
    batch = _batch(ctrl, family, sim, ("t", "X", "u", "e"))
    sets = gain_sets(cfg, base_cfg)
    G = 1 if sets is None else len(cfg.sets)

    def realisation(seed, t, X, base):
        sc = sample_scenario(jax.random.key(seed), base, family)
        d = jax.vmap(lambda ti, xi: disturbances(sc.disturbance, ti, xi))(t, X)
        mass = jax.vmap(lambda ti: true_params(sc.plant, sc.variation, ti).m)(t)
        return d, mass

    def fn(seeds, params, base, *sets):  # one program: the re-run and the realisations
        m, traj = batch(seeds, params, base, *sets)
        d, mass = jax.vmap(realisation, (0, None, 0, None))(seeds, traj["t"], traj["X"], base)
        return m, traj, d, mass

    extra = () if sets is None else (sets,)
    return jax.jit(fn).lower(np.zeros(G * k, np.int32), params, scenario, *extra).compile()


def worst_runs(cfg, base_cfg, seeds: dict[str, list[int]], program=None) -> dict:
    """Re-simulate the seeds of each compared set, ``seeds[label]`` (``k`` each, one batch)
    at ``report.worst_hz``: ``{label: {t (T,), X (k, T, 12), u (k, T, 4), e (k, T, 6),
    the disturbance realisation d (k, T, 6) (d1..d6 of Section 5 along the trajectory),
    the true mass m (k, T), the re-run metrics}}``. Without gain sets ``seeds`` has one
    controller; ``program``: its :func:`worst_program`, if already compiled."""
    seeds = {k: v for k, v in seeds.items() if v}
    if not seeds:
        return {}
    ents = {e.label: e for e in entries(cfg, base_cfg)}
    name = ents[next(iter(seeds))].controller
    k = len(next(iter(seeds.values())))
    if program is None:
        program = worst_program(cfg, base_cfg, name, k)
    _, params, scenario = make(name, config=base_cfg)
    extra = () if not cfg.sets else (gain_sets(cfg, base_cfg),)
    labels = list(ents) if cfg.sets else list(seeds)
    s = np.asarray([x for lab in labels for x in seeds[lab]], np.int32)
    m, traj, d, mass = jax.tree.map(np.asarray, program(s, params, scenario, *extra))
    out = {}
    for g, lab in enumerate(labels):
        sl = slice(g * k, (g + 1) * k)
        out[lab] = dict(
            seeds=list(seeds[lab]),
            t=traj["t"],
            X=traj["X"][sl],
            u=traj["u"][sl],
            e=traj["e"][sl],
            d=np.asarray(d)[sl],
            m=np.asarray(mass)[sl],
            metrics={f: v[sl] for f, v in m._asdict().items()},
        )
    return out
