"""The tuning problem's evaluations on the public batched evaluation
(:func:`jaxquad.sim.evaluate_pairs`): gain sets (log-gains ``theta``) x draws (a seed and
an amplitude scale), forward or with the gradient of the augmented Lagrangian.

A draw ``(seed, scale)`` is the family's scenario of ``seed`` with the amplitude ranges
:data:`~jaxquad.tune.config.STRESS_SCALED` times ``scale`` (traced: one program for every
scale). The base gains run on the same draws as every candidate, in the same program, as
exact values (not ``exp(log(gain))``). On CPU the lanes are split into equal chunks called
from one thread per core on one compiled program (:func:`jaxquad.jobs.map_chunks`, the
chunk runner's worker pool: XLA:CPU runs calls from several threads side by side); a
lane's numbers do not depend on the others, so the split changes nothing.
"""

from __future__ import annotations

import math
import os
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxquad.api import make
from jaxquad.jobs.chunks import map_chunks
from jaxquad.plant.family import DisturbanceFamily
from jaxquad.sim import evaluate_pairs
from jaxquad.sim.closed_loop import SimConfig
from jaxquad.tune.config import STRESS_SCALED, TuneConfig, mission_config
from jaxquad.tune.objective import lagrangian
from jaxquad.tune.params import GainSpace, gain_space

__all__ = ["Problem", "make_problem", "mission_problem", "draw_ranges", "lagrangian_loss"]


def draw_ranges(ranges, scales):
    """Per-draw :class:`~jaxquad.plant.family.FamilyRanges` (leaves (L, ...)): ``ranges``
    with the amplitude ranges times ``scales`` (L,)."""
    scaled = {f: getattr(ranges, f)[None] * scales[:, None] for f in STRESS_SCALED}
    rest = {
        f: jnp.broadcast_to(v, (scales.shape[0], *v.shape))
        for f, v in ranges._asdict().items()
        if f not in STRESS_SCALED
    }
    return ranges._replace(**scaled, **rest)


def _gains(space: GainSpace, base, thetas, is_base):
    """Gains (leaves (L, 6)): ``base`` where ``is_base``, else ``from_log(theta)``."""
    g = space.from_log(thetas, base)
    return jax.tree.map(lambda a, b: jnp.where(is_base[:, None], b[None], a), g, base)


class Problem(NamedTuple):
    cfg: TuneConfig
    controller: object
    params: object  # base gains + design
    scenario: object
    space: GainSpace
    family: DisturbanceFamily
    dtype: object
    workers: int  # threads calling the forward program (cores on CPU, 1 elsewhere)

    @property
    def theta0(self) -> np.ndarray:
        return self.space.to_log(self.params.gains)

    def sim(self, section: str, remat: bool = False, lanes: int = 0) -> SimConfig:
        """The section's rollout: its window, then a start-up window: the test's if it has
        one (``heldout.startup``), training's and validation's with
        ``objective.startup_ratio``. ``remat``: checkpointed for reverse mode over ``lanes``
        draws, every step, and also in blocks of ``gradient.remat_block`` steps (default:
        none while ``lanes x steps <= PER_STEP_LANE_STEPS``, else ~sqrt(steps))."""
        s = getattr(self.cfg, section)
        dt = self.cfg.train.dt
        n = int(round(s.duration / dt))
        block = self.cfg.gradient.remat_block
        if block is None:
            block = 0 if lanes * n <= PER_STEP_LANE_STEPS else max(1, int(math.sqrt(n)))
        startup = self.cfg.startup_window(section)  # heldout.py reports it, assess limits it
        return SimConfig(
            dt=dt,
            duration=s.duration,
            windows=(tuple(s.window),) + ((tuple(startup),) if startup else ()),
            remat=remat,
            remat_block=block if remat and 1 < block < n else 0,
        )

    def chunk(self, n_lanes: int) -> int:
        """Lanes per call for ``n_lanes`` lanes: one call per worker, in steps of 8."""
        per = -(-n_lanes // min(self.workers, n_lanes))
        return -(-per // 8) * 8

    def forward(self, thetas, seeds, scales, section: str = "train", chunk: int | None = None):
        """Metrics (numpy float64, leaves (P, S, ...)) of the sets ``thetas`` (P, n) and
        the base gains' (leaves (S, ...)) on the draws ``(seeds, scales)`` (S,), in calls
        of ``chunk`` lanes (default :meth:`chunk`; a fixed chunk reuses one program)."""
        thetas = np.asarray(thetas, np.float64)
        P, S = len(thetas), len(seeds)
        sets = np.concatenate([thetas, np.zeros((1, self.space.size))])
        is_base = np.repeat(np.arange(P + 1) == P, S)
        th = np.repeat(sets, S, 0)
        sd = np.tile(np.asarray(seeds, np.int32), P + 1)
        sc = np.tile(np.asarray(scales, np.float64), P + 1)
        L = len(sd)
        per = self.chunk(L) if chunk is None else chunk
        n_calls = -(-L // per)
        idx = np.concatenate([np.arange(L), np.full(n_calls * per - L, L - 1)])
        W = min(self.workers, n_calls)
        structure = self.family.structure
        fn = _forward_program(self.controller, structure, self.sim(section), self.space)
        ranges = self.family.ranges(self.dtype)

        parts = [None] * n_calls

        def call(w, _device):
            i = idx[w * per : (w + 1) * per]
            m = fn(
                self.params,
                self.scenario,
                ranges,
                jnp.asarray(th[i], self.dtype),
                jnp.asarray(sd[i]),
                jnp.asarray(sc[i], self.dtype),
                jnp.asarray(is_base[i]),
            )
            parts[w] = jax.tree.map(lambda a: np.asarray(a, np.float64), m._asdict())

        map_chunks(list(range(n_calls)), call, [jax.devices()[0]] * W)
        m = {k: np.concatenate([p[k] for p in parts])[:L] for k in parts[0]}
        m = {k: v.reshape(P + 1, S, *v.shape[1:]) for k, v in m.items()}
        return {k: v[:P] for k, v in m.items()}, {k: v[P] for k, v in m.items()}

    def _grad_args(self, theta, seeds, scales, base, nominal, lam, mu):
        sim, obj = self.sim("train", True, len(seeds)), self.cfg.objective
        fn = _grad_program(self.controller, self.family.structure, sim, self.space, obj)
        args = (
            self.params,
            self.scenario,
            self.family.ranges(self.dtype),
            jnp.asarray(theta, self.dtype),
            jnp.asarray(np.asarray(seeds, np.int32)),
            jnp.asarray(scales, self.dtype),
            {"chattering": jnp.asarray(base["chattering"], self.dtype)},
            jnp.asarray(nominal),
            jnp.asarray(lam, self.dtype),
            jnp.asarray(mu, self.dtype),
        )
        return fn, args

    def value_and_grad(self, theta, seeds, scales, base, nominal, lam, mu):
        """``(loss, g (4,), grad (n,))`` of :func:`~jaxquad.tune.objective.lagrangian` for
        one set ``theta`` (n,) on the draws, against the base gains' metrics ``base``
        (from :meth:`forward` on the same draws). Uses the program :meth:`precompile_grad`
        compiled, if it did."""
        fn, args = self._grad_args(theta, seeds, scales, base, nominal, lam, mu)
        pending = _COMPILING.get(id(fn))
        exe = pending.result() if pending is not None else fn
        loss, g, grad = exe(*args)
        return float(loss), np.asarray(g, np.float64), np.asarray(grad, np.float64)

    def precompile_grad(self, seeds, scales) -> None:
        """Start compiling the gradient program for draws shaped like ``(seeds, scales)`` in
        a background thread (the hybrid does, so that its gradient phase starts at once:
        the program takes ~1-2 min to compile on 2 cores, and the CMA-ES generations go on
        meanwhile). Same program, same numbers as compiling it on first use."""
        S = len(seeds)
        base = {"chattering": np.zeros((S, 1, 4))}
        fn, args = self._grad_args(
            self.theta0, seeds, scales, base, np.ones(S, bool), np.zeros(4), 1.0
        )
        if id(fn) not in _COMPILING:
            _COMPILING[id(fn)] = _POOL.submit(lambda: fn.lower(*args).compile())

    @staticmethod
    def compiling() -> bool:
        """Whether a background compile (:meth:`precompile_grad`) is still running: calls
        timed meanwhile share the cores with it."""
        return any(not f.done() for f in _COMPILING.values())


#: the gradient checkpoints every step and nothing more while draws x steps stay at most
#: this: the backward pass then keeps one carry per step (PTCM: ~540 bytes a draw-step in
#: float32, 0.64 GiB at 64 draws x 20 s; at this limit ~1.1 GiB, float64 twice that) and
#: recomputes each step once, where blocks of ~sqrt(steps) recompute every step twice.
#: Measured at 64 draws x 20 s: compile 27-47 s against 52-64 s, a call as fast or up to
#: ~15 % faster (``benchmarks.gradient_cost``, docs/tuning.md "Per-step checkpoints only")
PER_STEP_LANE_STEPS = 2**21
_POOL = ThreadPoolExecutor(1, thread_name_prefix="jaxquad-compile")
_COMPILING: dict = {}  # id(jitted program) -> Future of its compiled executable
#: most jitted tuning programs kept (a run uses 2-4; least recently used evicted first)
PROGRAMS_MAX = 8
_PROGRAMS: OrderedDict = OrderedDict()


def _cached(key, make):
    """The jitted program of ``key`` (``make()`` on a miss), in a bounded LRU; an evicted
    program's background compile is forgotten with it (so no id is ever reused)."""
    if key in _PROGRAMS:
        _PROGRAMS.move_to_end(key)
        return _PROGRAMS[key]
    fn = _PROGRAMS[key] = make()
    while len(_PROGRAMS) > PROGRAMS_MAX:
        _, old = _PROGRAMS.popitem(last=False)
        _COMPILING.pop(id(old), None)
    return fn


def _space_key(space: GainSpace):
    return (space.entries, space.log_lo.tobytes(), space.log_hi.tobytes())


def _forward_program(controller, structure, sim, space):
    key = ("forward", controller, structure, sim, _space_key(space))

    def make():
        @jax.jit
        def fn(params, scenario, ranges, thetas, seeds, scales, is_base):
            gains = _gains(space, params.gains, thetas, is_base)
            r = draw_ranges(ranges, scales)
            return evaluate_pairs(
                controller, params, scenario, seeds, gains, ranges=r, family=structure, cfg=sim
            )

        return fn

    return _cached(key, make)


def lagrangian_loss(controller, structure, sim, space, obj):
    """``loss(theta, params, scenario, ranges, seeds, scales, base, nominal, lam, mu) ->
    (value, g)``: :func:`~jaxquad.tune.objective.lagrangian` of the one set ``theta`` (n,)
    on the draws ``(seeds, scales)`` (S,), pure and differentiable in ``theta`` (what the
    gradient program differentiates, and ``benchmarks/gradient_cost.py`` times)."""

    def loss(theta, params, scenario, ranges, seeds, scales, base, nominal, lam, mu):
        S = seeds.shape[0]
        th = jnp.broadcast_to(theta, (S, theta.shape[0]))
        gains = _gains(space, params.gains, th, jnp.zeros(S, bool))
        r = draw_ranges(ranges, scales)
        m = evaluate_pairs(
            controller, params, scenario, seeds, gains, ranges=r, family=structure, cfg=sim
        )
        return lagrangian(m._asdict(), base, nominal, obj, lam, mu)

    return loss


def _grad_program(controller, structure, sim, space, obj):
    key = ("grad", controller, structure, sim, _space_key(space), obj.model_dump_json())

    def make():
        loss = lagrangian_loss(controller, structure, sim, space, obj)

        @jax.jit
        def fn(params, scenario, ranges, theta, seeds, scales, base, nominal, lam, mu):
            vg = jax.value_and_grad(loss, has_aux=True)
            (val, g), grad = vg(
                theta, params, scenario, ranges, seeds, scales, base, nominal, lam, mu
            )
            return val, g, grad

        return fn

    return _cached(key, make)


def make_problem(cfg: TuneConfig) -> Problem:
    """The :class:`Problem` of a configuration. A ``float64`` configuration needs
    ``jax_enable_x64`` switched on by the caller (the CLI does)."""
    if cfg.dtype == "float64" and not jax.config.jax_enable_x64:
        raise ValueError("dtype = 'float64' needs jax_enable_x64 (jaxquad.enable_x64_if_needed)")
    base = mission_config(cfg, cfg.reference)  # base_config, the design, the mission
    ctrl, params, scenario = make(cfg.controller, config=base, dtype=cfg.dtype)
    dtype = jnp.float64 if cfg.dtype == "float64" else jnp.float32
    space = gain_space(cfg, params.gains)
    dev = jax.devices()[0]
    workers = (os.cpu_count() or 1) if dev.platform == "cpu" else 1
    workers = int(os.environ.get("JAXQUAD_TUNE_WORKERS", workers))
    return Problem(cfg, ctrl, params, scenario, space, cfg.disturbance_family(), dtype, workers)


def mission_problem(problem: Problem, reference: dict, field: str = "reference") -> Problem:
    """``problem`` flying the mission ``reference`` (a ``[reference]`` table: its
    reference and X(0), :func:`~jaxquad.tune.config.mission_config`); the gains, the
    design, the family and the programs' settings unchanged."""
    cfg = mission_config(problem.cfg, reference, field)
    _, _, scenario = make(problem.cfg.controller, config=cfg, dtype=problem.cfg.dtype)
    return problem._replace(scenario=scenario)
