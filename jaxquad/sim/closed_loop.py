"""One unbatched closed-loop rollout: controller + RK4 plant in a ``lax.scan`` of static length.

The scan body is pure and branch-free on traced values (optionally wrapped in
``jax.checkpoint``), so the whole rollout is differentiable with respect to every leaf of the
controller parameters and the scenario. A run whose state leaves the envelope (non-finite
values, ``|phi|`` or ``|theta| >= pi/2``, position error beyond a bound) is flagged with its
time and frozen: divergence is data, never an exception or a NaN in the metrics.

Lanes. Every function of the closed loop (plant, disturbances, reference, controllers, fuzzy
systems, metrics) indexes and reduces its *leading* axes only, so each array may carry the
same trailing lane shape: ``rollout`` on a scenario whose ``x0`` is (12, L) runs L closed
loops at once, every per-run scalar an (L,) vector, every (6,) vector (6, L), and so on.
Per-run leaves (scenario, gains) then have the trailing L; leaves shared by all lanes (the
fuzzy design) have a trailing 1. This is the batch engine's layout (:mod:`jaxquad.batch`):
with the lanes innermost and the rule axes unrolled (:mod:`jaxquad.fuzzy.type_reduction`)
every operation of a step is a contiguous, vectorisable loop over the lanes, which a
``vmap`` (lanes outermost, inner axes of 3 or 9) is not. Lane ``i`` computes exactly the
arithmetic of an unbatched rollout of its own leaves.

Cursor. A piecewise reference that every lane has its own copy of (a mission per run) is
read through a cursor carried in the scan state, the segments of the current time and the
next (:mod:`jaxquad.plant.references.cursor`), instead of searching and looking up the
lane's segment table twice a step: the same arithmetic on the same coefficients (tested
bit for bit).

Table. A general reference that every lane shares (one mission for the batch) is evaluated
at every step time before the scan, and each step reads its row
(:mod:`jaxquad.plant.references.table`): a load instead of the evaluation chain XLA:CPU
copies into every consumer (docs/performance.md, "A shared reference read from a table").
The helix keeps its closed form.

Shifted frame. The plant state is carried as its offset from the reference (any kind,
:mod:`jaxquad.plant.references`), ``X - X_ref(t)``
(:func:`~jaxquad.plant.reference.reference_state`; the phi, theta entries of ``X_ref`` are
zero), advanced by the RK4 increment of the true state minus the reference's
closed-form increment (:func:`~jaxquad.plant.integrate.plant_step_offset`). In exact arithmetic this
is the same simulation; in float32 the position errors the controller sees are exact to ulps
of millimetres instead of being the difference of two positions of metres rounded to
2.4e-7 m (z reaches 12 m: 1e-6 m), which the high-gain loops turned into u2/u3 jitter 20 times
the float64 chattering. The controller receives the absolute state (for the attitude and
Eq. 10) and the offset (for the errors). The adaptive parameters and the metrics sums are
accumulated compensated (:mod:`jaxquad.numerics.compensated`).
"""

from __future__ import annotations

import dataclasses
import math
import operator
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from jaxquad.control.core import Controller
from jaxquad.numerics.fusion import materialize, materialize_mask
from jaxquad.numerics.unrolled import axis_all
from jaxquad.plant.integrate import plant_step_offset
from jaxquad.plant.reference import reference_state
from jaxquad.plant.references import PolyHarmonicReference
from jaxquad.plant.references import cursor as ref_cursor
from jaxquad.plant.references import table as ref_table
from jaxquad.plant.scenario import Scenario
from jaxquad.sim.metrics import (
    Metrics,
    envelope_penalty,
    metrics_finalize,
    metrics_init,
    metrics_update,
)

__all__ = ["SimConfig", "rollout", "Carry", "Trajectory", "lane_shape"]


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static configuration of a rollout, validated and compared by value (hashable: two
    equal configs share one compiled program; changing a field recompiles).

    ``windows``: metric windows ``(t0, t1)`` in s with ``0 <= t0 < t1 <= duration``; default
    ``((0, duration), (10, duration))`` when ``duration > 10``, else ``((0, duration),)``
    (resolved at construction: ``cfg._replace(duration=d)`` keeps the windows, add
    ``windows=None`` to derive them again).
    Invalid values raise ``ValueError`` naming the field and its allowed range.
    """

    dt: float = 1e-3
    duration: float = 80.0
    windows: tuple[tuple[float, float], ...] | None = None  # None: follow the duration
    decimate: int = 0  # keep every k-th step in the trajectory; 0 = metrics only
    max_position_error: float = 20.0  # m, divergence envelope
    max_angle: float = math.pi / 2  # rad, |phi|, |theta| envelope
    max_rate: float = 500.0  # m/s, rad/s: |rates| envelope (healthy runs stay below ~35)
    max_input: float = 1e4  # N, N m: |u| envelope (u1 peaks at ~360 N in the start-up)
    remat: bool = False  # wrap the scan body in jax.checkpoint
    remat_block: int = 0  # > 0: checkpoint blocks of this many steps too (nested, ~sqrt(T))
    noise: bool = False  # add Scenario.noise_std * N(0, 1) to the state the controller sees

    def __post_init__(self):
        def bad(field, allowed):
            return ValueError(f"SimConfig.{field} must be {allowed}, got {getattr(self, field)!r}")

        for f in ("dt", "duration", "max_position_error", "max_angle", "max_rate", "max_input"):
            try:
                object.__setattr__(self, f, float(getattr(self, f)))
            except (TypeError, ValueError):
                raise bad(f, "a real number") from None
        if not self.dt > 0:
            raise bad("dt", "> 0")
        if not self.duration >= self.dt:
            raise bad("duration", f">= dt = {self.dt:g} (at least one step)")
        try:
            object.__setattr__(self, "decimate", operator.index(self.decimate))
        except TypeError:
            raise bad("decimate", "an integer >= 0 (0 = metrics only)") from None
        if self.decimate < 0:
            raise bad("decimate", ">= 0 (0 = metrics only)")
        if not (isinstance(self.remat_block, int) and self.remat_block >= 0):
            raise bad("remat_block", "an integer >= 0 (0 = no block checkpoints)")
        if self.remat_block and self.decimate:
            raise bad("remat_block", "0 when decimate > 0 (checkpoint metrics-only rollouts)")
        if not self.max_position_error > 0:
            raise bad("max_position_error", "> 0")
        if not 0 < self.max_angle <= math.pi / 2:
            raise bad("max_angle", "in (0, pi/2]")
        for f in ("max_rate", "max_input"):
            if not getattr(self, f) > 0:
                raise bad(f, "> 0")
        d = float(self.duration)
        windows = self.windows
        if windows is None:
            windows = ((0.0, d), (10.0, d)) if d > 10 else ((0.0, d),)
        try:
            windows = tuple((float(t0), float(t1)) for t0, t1 in windows)
        except (TypeError, ValueError):
            raise bad("windows", "a sequence of (t0, t1) pairs") from None
        object.__setattr__(self, "windows", windows)
        if not windows:
            raise bad("windows", "a non-empty sequence of (t0, t1) pairs")
        for t0, t1 in windows:
            if not 0 <= t0 < t1 <= d:
                raise ValueError(
                    f"SimConfig.windows must satisfy 0 <= t0 < t1 <= duration = {d:g}, "
                    f"got ({t0:g}, {t1:g})"
                )

    def _replace(self, **changes) -> SimConfig:
        """``dataclasses.replace`` (the NamedTuple spelling, kept for callers)."""
        return dataclasses.replace(self, **changes)

    @property
    def n_steps(self) -> int:
        n = int(round(self.duration / self.dt))
        k = max(self.decimate, 1)
        return -(-n // k) * k


class Trajectory(NamedTuple):
    """A decimated rollout record (leading time axis); read by name or key, ``traj["X"]``."""

    t: Array  # (T,) s
    X: Array  # (T, 12) plant state
    u: Array  # (T, 4) inputs
    e: Array  # (T, 6) tracking errors X_d - X
    s: Array  # (T, 6) sliding surfaces
    phi_d: Array  # (T,) Eq. 10 outputs
    theta_d: Array

    def __getitem__(self, key):
        return getattr(self, key) if isinstance(key, str) else tuple.__getitem__(self, key)


class Carry(NamedTuple):
    """The scan state. A lane that has diverged carries the initial plant and controller
    states in ``offset`` and ``ctrl`` (the benign input of its discarded steps) and, when a
    trajectory is recorded, its last healthy offset in ``last``."""

    offset: Array  # (12,) X - X_ref(t): the plant state in the shifted frame (module docstring)
    ctrl: object
    acc: object
    u_prev: Array
    alive: Array
    t_div: Array
    last: Array | None = None  # (12,) a diverged lane's offset at t_div - dt (decimate > 0)
    cursor: object = None  # where a per-lane piecewise reference is (references.cursor)


def lane_shape(sc: Scenario) -> tuple[int, ...]:
    """The trailing lane shape of a scenario: ``()`` for one run, ``(L,)`` for L lanes."""
    return tuple(sc.x0.shape[1:])


def _input_ok(u: Array, cfg: SimConfig) -> Array:
    """Finite inputs inside the ``max_input`` envelope (else the run diverges at this step)."""
    return axis_all(jnp.isfinite(u), 0) & axis_all(jnp.abs(u) < cfg.max_input, 0)


def _healthy(offset: Array, e: Array, cfg: SimConfig) -> Array:
    """The envelope of a state (in the shifted frame: the rates are relative to the
    reference's, the attitude absolute)."""
    finite = axis_all(jnp.isfinite(offset), 0)
    att = axis_all(jnp.abs(offset[1:3]) < cfg.max_angle, 0)
    rates = axis_all(jnp.abs(offset[6:]) < cfg.max_rate, 0)
    pos = axis_all(jnp.abs(e[jnp.array([0, 4, 5])]) < cfg.max_position_error, 0)
    return finite & att & rates & pos


#: the most table entries (steps x 30) a shared reference is tabulated for (96 MB in float64)
MAX_TABLE = 12_000_000


def _use_table(ref, lanes, cfg: SimConfig) -> bool:
    """Tabulate a general reference that every lane shares (no lane axis, or lane axes of 1)
    before the scan (:mod:`jaxquad.plant.references.table`); the helix keeps its closed form."""
    if not isinstance(ref, PolyHarmonicReference) or 30 * cfg.n_steps > MAX_TABLE:
        return False
    return all(n == 1 for n in ref.knots.shape[1:]) and not _use_cursor(ref, lanes)


def _use_cursor(ref, lanes) -> bool:
    """Carry a cursor (:mod:`jaxquad.plant.references.cursor`) for a piecewise reference of
    several segments that every lane has its own copy of (a shared one is tabulated
    instead, :func:`_use_table`)."""
    if not isinstance(ref, PolyHarmonicReference) or ref.knots.shape[0] < 2:
        return False
    return bool(lanes) and ref.knots.shape[1:] == lanes


def _parts(controller: Controller, params, sc: Scenario, cfg: SimConfig):
    """``(init, step, finish)`` of one closed loop: ``init() -> carry``,
    ``step(carry, k) -> (carry, out)``, ``finish(carry) -> metrics``."""
    dtype, lanes = sc.x0.dtype, lane_shape(sc)
    dt = jnp.asarray(cfg.dt, dtype)
    windows = jnp.asarray(cfg.windows, dtype).reshape((-1, 2) + (1,) * len(lanes))
    ref = sc.reference

    def noise(key_data, k):
        key = jax.random.fold_in(jax.random.wrap_key_data(key_data), k)
        return jax.random.normal(key, (12,), dtype)

    for _ in lanes:  # one key per lane (the raw key data carries the lane axes last)
        noise = jax.vmap(noise, in_axes=(-1, None), out_axes=-1)

    # the initial state, computed once (a scan constant): also the benign input of frozen lanes
    offset0 = sc.x0 - reference_state(ref, jnp.zeros((), dtype))
    ctrl0 = controller.init(params, sc.x0)
    cursor = _use_cursor(ref, lanes)
    table = ref_table.tabulate(ref, cfg.n_steps, dt) if _use_table(ref, lanes, cfg) else None

    def step(carry: Carry, k):
        # stored once: computed inside each fusion, the scan index is a load LLVM cannot
        # hoist, which keeps those loops scalar (:mod:`jaxquad.numerics.fusion`)
        t = materialize(k.astype(dtype) * dt)
        # a piecewise reference per lane is read through its cursor: two segments, not K;
        # a general reference shared by the lanes from its table, one row per step
        if table is not None:
            ref_t = ref_table.at(table, k)
        else:
            ref_t = ref if carry.cursor is None else ref_cursor.view(ref, carry.cursor)
        sc_t = sc if ref_t is ref else sc._replace(reference=ref_t)
        # a frozen (diverged) lane carries its initial state instead of the state that
        # diverged, so the discarded step is finite and its gradient 0, not 0 * inf = NaN
        # (stored there when it diverges: no select of the whole state at every step)
        alive, offset, ctrl_in = carry.alive, carry.offset, carry.ctrl
        obs = offset + sc.noise_std * noise(sc.noise_key, k) if cfg.noise else offset
        X_obs = reference_state(ref_t, t) + obs  # the same X_ref(t) as the plant step's (CSE)
        u, ctrl, aux = controller.step(params, ctrl_in, X_obs, t, ref_t, dt, offset=obs)
        # an input outside the envelope ends the run here, and never reaches the plant: the
        # discarded step stays finite, so its gradient is 0, not 0 * inf. The masks are
        # stored once: the backward pass reads them in every cotangent's select, and XLA:CPU
        # would recompute their chains of ands inside each (gradient 2x slower, measured)
        u_ok = materialize_mask(_input_ok(u, cfg))
        new = plant_step_offset(sc_t, t, offset, jnp.where(u_ok, u, jnp.zeros_like(u)), dt)
        # tracking error of the true state (the controller saw ``obs``): X_d - X
        e = aux["e"] + (obs - offset)[:6] if cfg.noise else aux["e"]
        ok = materialize_mask(alive & u_ok & _healthy(new, e, cfg))
        # phi, theta of X_ref are zero: the offset's attitude is the attitude
        pen = envelope_penalty(e, offset, cfg.max_position_error, cfg.max_angle)
        counted = alive & u_ok
        acc = metrics_update(
            carry.acc, windows, t, e, u, carry.u_prev, aux["sat"], counted, dt, pen
        )
        keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, old)  # noqa: E731
        # the recorded state (dropped by XLA when only metrics are kept); a frozen lane stays
        # where it diverged (its last healthy state)
        healthy = offset if carry.last is None else jnp.where(alive, offset, carry.last)
        X = reference_state(ref, jnp.where(alive, t, carry.t_div - dt)) + healthy
        nxt = Carry(
            offset=keep(new, offset0),
            # carry.ctrl (ctrl0 in a frozen lane) as an operand lets XLA update the carried
            # buffers in place: with ctrl0 alone it copied 11 of them in every step
            ctrl=keep(ctrl, jax.tree.map(lambda a, b: jnp.where(alive, a, b), ctrl0, carry.ctrl)),
            acc=acc,
            u_prev=jnp.where(alive, u, carry.u_prev),
            alive=ok,
            t_div=jnp.where(alive & ~ok, t + dt, carry.t_div),
            last=None if carry.last is None else healthy,
            # the next step's time as that step computes it
            cursor=None
            if carry.cursor is None
            else ref_cursor.advance(ref, carry.cursor, materialize((k + 1).astype(dtype) * dt)),
        )
        out = Trajectory(t, X, u, e, aux["s"], aux["phi_d"], aux["theta_d"])
        return nxt, out

    def init():
        return Carry(
            offset0,
            ctrl0,
            metrics_init(len(cfg.windows), dtype, lanes),
            jnp.zeros((4, *lanes), dtype),
            jnp.full(lanes, True),
            jnp.full(lanes, jnp.inf, dtype),
            offset0 if cfg.decimate > 0 else None,
            ref_cursor.init(ref, jnp.zeros((), dtype)) if cursor else None,
        )

    def finish(carry: Carry) -> Metrics:
        return metrics_finalize(carry.acc, windows, dt, ~carry.alive, carry.t_div)

    return init, step, finish


def rollout(controller: Controller, params, sc: Scenario, cfg: SimConfig):
    """Simulate one closed loop; returns ``(metrics, trajectory)``.

    ``cfg.remat`` checkpoints every step for reverse mode (memory: one carry per step);
    adding ``cfg.remat_block = b`` (~sqrt(n_steps)) also checkpoints blocks of b steps, so
    the backward pass holds about ``n/b + b`` carries instead of n.

    ``metrics``: dict of arrays -- per window (W, ...) ``ms`` (mean square), ``rmse``,
    ``max_abs`` (W, 6), ``chattering``/``effort`` (W, 4), ``saturated_steps``, ``samples``,
    ``divergence_penalty`` (W,) (:func:`~jaxquad.sim.metrics.envelope_penalty`), plus ``diverged``
    and ``t_diverged`` (inf if healthy). ``trajectory`` is None when ``cfg.decimate == 0``, else a
    dict of arrays with a leading time axis sampled every ``decimate`` steps: ``t``, ``X``
    (12,), ``u`` (4,), ``e`` (6,), ``s`` (6,), ``phi_d``, ``theta_d``.
    """
    init, step, finish = _parts(controller, params, sc, cfg)
    if cfg.remat:
        step = jax.checkpoint(step)
    n = cfg.n_steps

    def advance(c, k):
        return step(c, k)[0], None

    if cfg.decimate <= 0 and cfg.remat_block > 0:
        # nested checkpointing: the backward pass keeps one carry per block and recomputes a
        # block at a time (one carry per step inside it with remat=True): memory ~ (n/b + b)
        b = cfg.remat_block
        full = n // b

        @jax.checkpoint
        def chunk(c, base):
            return jax.lax.scan(advance, c, base + jnp.arange(b))[0], None

        carry, _ = jax.lax.scan(chunk, init(), jnp.arange(full) * b)
        carry, _ = jax.lax.scan(advance, carry, jnp.arange(full * b, n))
        traj = None
    elif cfg.decimate <= 0:
        carry, _ = jax.lax.scan(advance, init(), jnp.arange(n))
        traj = None
    else:
        # one flat scan over the steps that writes step i's record into slot ceil(i / k) of
        # a carried buffer: slot j keeps the last write, step j k (the steps after it write
        # slot j + 1 until step (j + 1) k). A scan nested in a scan over the blocks ran
        # each step 25 % slower on XLA:CPU (measured), and per block more.
        k = cfg.decimate
        c0 = init()
        shapes = jax.eval_shape(lambda c: step(c, jnp.zeros((), jnp.int32))[1], c0)
        slots = n // k + 1  # the last one takes the steps after the last record

        def record(cb, i):
            c, buf = cb
            c, out = step(c, i)
            j = (i + (k - 1)) // k
            buf = jax.tree.map(
                lambda b, o: jax.lax.dynamic_update_index_in_dim(b, o, j, 0), buf, out
            )
            return (c, buf), None

        buf0 = jax.tree.map(lambda a: jnp.zeros((slots, *a.shape), a.dtype), shapes)
        (carry, buf), _ = jax.lax.scan(record, (c0, buf0), jnp.arange(n))
        traj = jax.tree.map(lambda b: b[:-1], buf)
    return finish(carry), traj
