"""The tuning driver: a strategy's generations within a budget, validation, the pick,
checkpoints.

Splits (docs/tuning.md, "Honest splits"): generation g trains on fresh draws
(:func:`train_draws`): ``train.seeds`` over the training horizon with the amplitude scales
``train.scales`` cycled over them, and ``train.long`` over the validation horizon with the
largest scale (their per-seed chattering and divergence enter the constraints), plus
``train.replay`` long draws that replay the earlier training draws that broke the most
sets when last run (:func:`update_hard`). Every ``validation.every`` generations the
strategy's favourite and the best feasible set of that generation are evaluated on the
fixed validation draws (``validation.seeds`` seeds, nominal and with the amplitudes x
``validation.scale``, over the validation horizon). Nothing the strategy sees depends on
validation, so the sets wait and are validated in blocks that fill the workers' calls
(:data:`BLOCK_ROUNDS`): a lane's numbers do not depend on the lanes beside it
(``tests/test_batch.py``), so a block gives each set the numbers it would get alone, at
about a third of the cost of one call per generation (docs/tuning.md). The feasible
validated sets, best first, go through the screen (:func:`screen`: every constraint
again, on more validation seeds the pick was not chosen on, each set also walked back
toward the base gains); the first (set, walk) that passes is the result (the base gains if
none does): every choice is made on training or validation
draws. The test seeds (``heldout``) are only evaluated after the pick
(:mod:`jaxquad.tune.heldout`).

Budget: ``"Ng"`` runs N generations (the same result on every machine); a wall-clock
budget stops before the next generation would end past it, keeping time for the waiting
validations, the screen and the test evaluation (estimated from the calls over the
validation horizon). The checkpoint (``checkpoint.pkl``, atomic, after every generation)
holds the generation, the strategy's state (its rng included), the history, the validated
sets and those waiting; ``--resume`` continues from it, so a run resumed after ``kill -9``
with a generation budget is bit-identical to an uninterrupted one. A resumed wall-clock
run continues with the time that was left.
"""

from __future__ import annotations

import os
import pickle
import time
from pathlib import Path
from statistics import NormalDist
from typing import NamedTuple

import numpy as np

from jaxquad.jobs.files import atomic_write
from jaxquad.tune import strategies
from jaxquad.tune.config import parse_budget
from jaxquad.tune.objective import Assessment, assess, draw_failures, ratio_bound
from jaxquad.tune.problem import Problem
from jaxquad.tune.strategies.base import Told

__all__ = [
    "CHECKPOINT",
    "StudyResult",
    "failures",
    "pick_rounds",
    "rounds",
    "run_study",
    "screen",
    "train_draws",
    "update_hard",
    "validation_draws",
    "walked",
]

CHECKPOINT = "checkpoint.pkl"
VAL_FIELDS = ("f", "rms", "diverged", "violation")
#: screen calls a wall-clock budget keeps time for (the default problem's three streams
#: needed 1, 1 and 5; a call is 5 sets x 576 draws x 80 s, ~95 s on the 2-core machine)
SCREEN_CALLS = 2
#: walked sets a screen call flies (one program: these and the base)
SCREEN_SETS = 4
#: waiting sets are validated when the next ones would not fit in this many rounds of the
#: workers' calls (the default problem: 24 sets, 12 generations, in 8 calls of 104 lanes)
BLOCK_ROUNDS = 4


class StudyResult(NamedTuple):
    theta: np.ndarray  # (n,) the pick (the base's log-gains if no set was feasible)
    picked: int  # row of `validated` that was picked, -1: the base gains
    generations: int
    history: list  # dict per generation
    validated: list  # dict per validated set (validation.csv)
    timings: dict  # seconds: compile, train, validation, total
    stopped: str  # "budget", "generations", "seed range"
    resumed_from: int | None  # the checkpoint's generation a resumed run started at
    chunk: int | None = None  # lanes per call of the validation horizon's program
    walk: float = 1.0  # the pick is theta0 + walk (validated[picked] - theta0) (the screen)
    screen_cut: bool = False  # a wall-clock budget ran out in the screen before a set passed


def train_draws(cfg, gen: int, hard=()):
    """Seeds and amplitude scales of generation ``gen``'s training draws: ``(seeds (S,),
    scales (S,))`` over the training horizon and ``(seeds (L + R,), scales (L + R,))`` over
    the validation horizon (``train.long`` fresh and ``train.replay`` replay slots, at the
    largest of ``train.scales``). Generation g draws the seeds ``seed_start + g (S + L + R)
    + arange(S + L + R)``; the replay slots take the seeds ``hard`` (hardest first, see
    :func:`update_hard`) instead of theirs, as many as there are."""
    t = cfg.train
    S, L, R = t.seeds, t.long, t.replay
    seeds = (t.seed_start + gen * t.draws + np.arange(t.draws)).astype(np.int32)
    h = np.asarray(list(hard)[:R], np.int32)
    seeds[S + L : S + L + len(h)] = h
    scales = np.resize(np.asarray(t.scales, np.float64), S)
    return (seeds[:S], scales), (seeds[S:], np.full(L + R, max(t.scales)))


def update_hard(hard: dict, seeds, fails) -> dict:
    """The pool of hard training draws after a generation: ``hard`` maps a seed to the
    number of sets that failed it when last run; the long draws ``seeds`` just run are
    re-scored with ``fails`` (:func:`~jaxquad.tune.objective.draw_failures`), and a seed
    no set failed leaves the pool. Ordered hardest first (ties: the smaller seed)."""
    pool = {int(k): int(v) for k, v in hard.items() if k not in set(map(int, seeds))}
    pool.update({int(s): int(f) for s, f in zip(seeds, fails, strict=True) if f > 0})
    return dict(sorted(pool.items(), key=lambda kv: (-kv[1], kv[0])))


def validation_draws(cfg):
    """Seeds, scales, nominal and stressed masks of the validation draws: each seed once
    nominal and once with the amplitudes x ``validation.scale``."""
    v = cfg.validation
    s = v.seed_start + np.arange(v.seeds, dtype=np.int32)
    scales = np.r_[np.ones(v.seeds), np.full(v.seeds, v.scale)]
    return np.r_[s, s], scales, *_masks(scales)


def _masks(scales):
    """Nominal (scale 1) and stressed draws; with no stressed draw, the nominal ones are
    also the per-seed constraint's."""
    nominal = scales == 1.0
    stressed = ~nominal if (~nominal).any() else nominal
    return nominal, stressed


def failures(cfg, a: Assessment, k: int) -> str:
    """Which validation limits set ``k`` fails, and by how much ("" if feasible)."""
    o, out = cfg.objective, []
    for j in cfg.constrained_inputs:
        r = a.ratio[k, j]
        if not (np.isnan(r) or r <= 1 + o.tolerance):  # (nan: no nominal draw)
            out.append(f"u{j + 1} seed-mean ratio {r:.4f} > {1 + o.tolerance:.4g}")
        w = a.worst[k, j]
        if not w <= o.max_seed_ratio:
            out.append(f"u{j + 1} stressed seed ratio {w:.3g} > {o.max_seed_ratio:g}")
        if a.startup is not None and not a.startup[k, j] <= o.startup_ratio:
            out.append(f"u{j + 1} start-up ratio {a.startup[k, j]:.3g} > {o.startup_ratio:g}")
    if a.diverged[k]:
        out.append(f"{int(a.diverged[k])} diverged")
    return "; ".join(out)


def screen_draws(cfg):
    """Seeds, scales, nominal and stressed masks of the screen: the
    ``validation.screen_seeds`` seeds after the validation seeds at ``validation.scale``,
    and the first ``validation.screen_nominal`` of them (at most all) once more nominal."""
    v = cfg.validation
    s = v.seed_start + v.seeds + np.arange(v.screen_seeds, dtype=np.int32)
    n = min(v.screen_nominal, v.screen_seeds)
    scales = np.r_[np.ones(n), np.full(len(s), v.scale)]
    nominal = np.arange(len(scales)) < n  # (not scales == 1: validation.scale may be 1)
    return np.r_[s[:n], s], scales, nominal, ~nominal


def walked(theta0, theta, t: float) -> np.ndarray:
    """``theta0 + t (theta - theta0)``: ``theta`` walked back toward the base log-gains
    (``t = 1``: ``theta`` itself, bit for bit)."""
    theta = np.asarray(theta, np.float64)
    return theta if t == 1 else np.asarray(theta0, np.float64) + t * (theta - theta0)


def rounds(lanes: int, chunk: int, workers: int) -> int:
    """Rounds of ``workers`` calls of ``chunk`` lanes side by side that ``lanes`` lanes take
    (:meth:`~jaxquad.tune.problem.Problem.forward` pads the last call)."""
    calls = -(-lanes // chunk)
    return -(-calls // max(1, workers))


def pick_rounds(cfg, chunk: int, workers: int, sets: int = 0) -> tuple[int, int, int]:
    """Rounds (:func:`rounds`) of what a run does after its last generation: validating
    ``sets`` waiting sets, one screen call, the test evaluation (``heldout``; the pick and
    the base on every seed and scale)."""
    h = cfg.heldout
    n_val, n_screen = len(validation_draws(cfg)[0]), len(screen_draws(cfg)[0])
    return (
        rounds((sets + 1) * n_val, chunk, workers) if sets else 0,
        rounds((SCREEN_SETS + 1) * n_screen, chunk, workers) if n_screen else 0,
        rounds(2 * h.seeds * (1 + len(h.scales)), chunk, workers),
    )


def screen(
    cfg,
    problem,
    validated: list,
    order: list,
    chunk: int,
    deadline: float | None = None,
    reserved: int = SCREEN_CALLS,
) -> tuple[int, float, bool]:
    """The screen of the pick: the feasible validated sets in ``order`` (best first, at most
    ``validation.screen_candidates``; a set validated twice is screened once), each walked
    back toward the base gains, ``theta0 + t (theta - theta0)`` for ``t`` in
    ``validation.screen_walk`` in that order, four (set, t) a call, on :func:`screen_draws`,
    seeds the pick was not chosen on. A walked set passes when it meets every constraint
    of the problem there, as on validation: the seed-mean chattering limit on the nominal
    draws (none: not checked), with a margin: the one-sided ``validation.screen_confidence``
    upper bound of the ratio (:func:`~jaxquad.tune.objective.ratio_bound`) must be within
    it; the per-seed ``max_seed_ratio`` on the stressed ones; no divergence. Returns the row
    of ``validated`` and the ``t`` of the first pair that passes (-1, 1.0: none), and
    whether ``deadline`` (a :func:`time.perf_counter` time; a wall-clock budget) cut the
    screen short: after the first ``reserved`` calls (what the budget kept time for), a
    call that would end past it is not made, and no set passed. Every screened row gets a
    ``screen`` entry (passed, its ``t``, diverged, seed-mean ratio, its bound and the worst
    stressed ratio per input, the limits failed): the passing pair's, else the first
    ``t``'s, with every ``t``'s entry under ``screen_walk``."""
    seeds, scales, nominal, stressed = screen_draws(cfg)
    z = NormalDist().inv_cdf(cfg.validation.screen_confidence)
    limit = 1 + cfg.objective.tolerance
    theta0 = np.asarray(problem.theta0, np.float64)
    seen, todo = set(), []
    for i in order:
        key = validated[i]["theta"].tobytes()
        if key not in seen:
            seen.add(key)
            todo.append(i)
    todo = todo[: cfg.validation.screen_candidates]
    pairs = [(i, t) for i in todo for t in cfg.validation.screen_walk]
    call_s = 0.0
    for n, c in enumerate(range(0, len(pairs), SCREEN_SETS)):
        if deadline is not None and n >= reserved and time.perf_counter() + call_s > deadline:
            return -1, 1.0, True
        t1 = time.perf_counter()
        group = pairs[c : c + SCREEN_SETS]
        thetas = [walked(theta0, validated[i]["theta"], t) for i, t in group]
        thetas += [thetas[-1]] * (SCREEN_SETS - len(thetas))  # one program: the same sets a call
        m, b = problem.forward(np.stack(thetas), seeds, scales, "validation", chunk)
        call_s = max(call_s, time.perf_counter() - t1)
        a = assess(m, b, nominal, stressed, cfg.objective)
        bound = ratio_bound(m, b, nominal, z)
        for k, (i, t) in enumerate(group):
            fails = [failures(cfg, a, k)] if not a.feasible[k] else []
            for j in cfg.constrained_inputs if nominal.sum() > 1 else ():
                if a.ratio[k, j] <= limit and not bound[k, j] <= limit:  # the margin's own
                    fails.append(f"u{j + 1} seed-mean bound {bound[k, j]:.4f} > {limit:.4g}")
            entry = {
                "passed": not fails,
                "t": float(t),
                "diverged": int(a.diverged[k]),
                "ratio": [float(r) for r in a.ratio[k]],
                "bound": [float(r) for r in bound[k]],
                "worst": [float(w) for w in a.worst[k]],
                "fails": "; ".join(fails),
            }
            walk = validated[i].setdefault("screen_walk", [])
            walk.append(entry)
            validated[i]["screen"] = entry if not fails else walk[0]
            if not fails:
                return i, float(t), False
    return -1, 1.0, False


def _seed_cap(cfg) -> int:
    """Generations before the training stream would reach another split's seeds."""
    t, starts = cfg.train, (cfg.validation.seed_start, cfg.heldout.seed_start, 2**31)
    nxt = min(s for s in starts if s > t.seed_start)
    return max(1, (nxt - t.seed_start) // t.draws)


def _fingerprint(cfg) -> str:
    return cfg.model_dump_json(exclude={"budget"})


def _concat(a, b):
    """Metrics of two sets of draws side by side (draw axis 1; the base's axis 0)."""
    (m1, b1), (m2, b2) = a, b
    m = {k: np.concatenate([m1[k], m2[k]], 1) for k in m1}
    return m, {k: np.concatenate([b1[k], b2[k]], 0) for k in b1}


def run_study(
    cfg,
    problem: Problem,
    out: Path | None = None,
    resume: bool = False,
    progress=None,
    started: float | None = None,
):
    """Run the strategy of ``cfg.method`` within ``cfg.budget``; returns a
    :class:`StudyResult`. ``progress(gen, total, info)`` after each generation (``total``
    an estimate with a wall-clock budget; ``info``: ``val`` the best feasible validation
    position RMS (m), ``through`` the last generation validated so far (sets wait for a
    block), ``left`` the seconds left, ``feasible`` the generation's feasible count)."""
    t_start = time.perf_counter() if started is None else started
    kind, amount = parse_budget(cfg.budget)
    theta0 = problem.theta0
    strat = strategies.make(cfg, theta0, problem.space.log_lo, problem.space.log_hi)
    vs, vsc, vnom, vstr = validation_draws(cfg)
    ckpt = None if out is None else Path(out) / CHECKPOINT
    if resume and ckpt is not None and ckpt.exists():
        ck = pickle.loads(ckpt.read_bytes())
        if ck["fingerprint"] != _fingerprint(cfg):
            from jaxquad.config import ConfigError

            raise ConfigError(f"--resume: {ckpt} was written by another configuration")
        gen, state, history, validated = ck["gen"], ck["state"], ck["history"], ck["validated"]
        timings, spent0, hard = ck["timings"], ck["spent"], ck["hard"]
        waiting, round_s = ck.get("waiting", []), ck.get("round_s")
        resumed_from = gen
    else:
        resumed_from = None
        gen, state, history, validated, hard = 0, strat.init(), [], [], {}
        timings, spent0 = {"compile": 0.0, "train": 0.0, "validation": 0.0}, 0.0
        waiting, round_s = [], None  # (generation, theta, source) to validate; s per round
    cap = _seed_cap(cfg)
    # one program for every call over the validation horizon: validation, long draws, screen
    long_lanes = (strat.popsize + 1) * (cfg.train.long + cfg.train.replay)
    val_chunk = problem.chunk(max(3 * len(vs), long_lanes))
    workers = getattr(problem, "workers", 1)
    block = BLOCK_ROUNDS * workers * val_chunk  # lanes a block fills
    v = cfg.validation
    screen_calls = min(SCREEN_CALLS, -(-v.screen_candidates * len(v.screen_walk) // SCREEN_SETS))

    def spent():
        return spent0 + time.perf_counter() - t_start

    def timed(dt, lanes):
        """Keep the fastest seconds per round (:func:`rounds`) over the validation horizon
        seen so far (not while a background compile shares the cores: the hybrid's)."""
        nonlocal round_s
        if getattr(problem, "compiling", lambda: False)():
            return
        r = dt / rounds(lanes, val_chunk, workers)
        round_s = r if round_s is None else min(round_s, r)

    def reserve(sets, screen=True):
        """Seconds to keep for validating ``sets`` waiting sets, ``screen_calls`` screen
        calls (``screen``) and the test."""
        if round_s is None:
            return 0.0
        val, scr, test = pick_rounds(cfg, val_chunk, workers, sets)
        n = val + (screen_calls * scr if screen else 0) + test
        return 1.3 * round_s * n + 8.0  # 30 %: calls vary; 8 s: the outputs

    def validate():
        """Validate the waiting sets in one forward call."""
        t1 = time.perf_counter()
        thetas = np.stack([w[1] for w in waiting])
        m, b = problem.forward(thetas, vs, vsc, "validation", val_chunk)
        a = assess(m, b, vnom, vstr, cfg.objective)
        dt = time.perf_counter() - t1
        timed(dt, (len(waiting) + 1) * len(vs))
        timings["validation"] += dt
        for k, (g, th, src) in enumerate(waiting):
            validated.append(
                {
                    "generation": g,
                    "source": src,
                    **{f: float(getattr(a, f)[k]) for f in VAL_FIELDS},
                    **{f"ratio_u{j + 1}": float(a.ratio[k, j]) for j in range(4)},
                    **{f"stressed_worst_u{j + 1}": float(a.worst[k, j]) for j in range(4)},
                    "feasible": bool(a.feasible[k]),
                    "fails": failures(cfg, a, k),
                    "theta": np.asarray(th, np.float64),
                }
            )
        waiting.clear()

    def best_val():
        """Validation position RMS (m, nominal draws) of the best feasible set so far."""
        ok = [(v["f"], v["rms"]) for v in validated if v["feasible"]]
        return min(ok)[1] if ok else float("nan")

    def save():
        if ckpt is None:
            return
        ck = dict(
            fingerprint=_fingerprint(cfg), gen=gen, state=state, history=history,
            validated=validated, waiting=waiting, round_s=round_s, timings=timings,
            spent=spent(), hard=hard,
        )  # fmt: skip
        atomic_write(ckpt, pickle.dumps(ck))

    if cfg.method == "hybrid":  # its gradient phase starts with its program compiled
        problem.precompile_grad(*train_draws(cfg, 0)[0])
    stopped = "budget"
    last_gen_s = None
    pause = float(os.environ.get("JAXQUAD_TUNE_PAUSE", "0") or 0)
    while True:
        if kind == "generations" and gen >= amount:
            stopped = "generations"
            break
        if gen >= cap:
            stopped = "seed range"
            break
        if kind == "seconds" and last_gen_s is not None:
            # the next generation must end in time to validate what waits then
            sets = len(waiting) + 2 * ((gen + 1) % cfg.validation.every == 0)
            if spent() + last_gen_s + reserve(sets) > amount:
                break
        # the share of the generations' budget spent: a wall-clock budget's generations
        # get what the pick's reserve leaves (the hybrid switches on it)
        if kind == "generations":
            frac = gen / amount
        else:
            frac = min(1.0, spent() / max(amount - reserve(len(waiting) + 2), 1e-9))
        t1 = time.perf_counter()
        ask = strat.ask(state, frac)
        (seeds, scales), (lseeds, lscales) = train_draws(cfg, gen, hard)
        replayed = min(len(hard), cfg.train.replay)
        nom_short, stressed = _masks(scales)
        nominal = nom_short
        short = m, b = problem.forward(ask.thetas, seeds, scales, "train")
        if len(lseeds):
            t2 = time.perf_counter()
            long = problem.forward(ask.thetas, lseeds, lscales, "validation", val_chunk)
            if gen or history:  # (not the call that compiled the program)
                timed(time.perf_counter() - t2, (len(ask.thetas) + 1) * len(lseeds))
            hard = update_hard(hard, lseeds, draw_failures(*long, cfg.objective))
            m, b = _concat(short, long)
            nominal = np.r_[nominal, np.zeros(len(lseeds), bool)]
            stressed = np.r_[stressed, np.ones(len(lseeds), bool)]
        a = assess(m, b, nominal, stressed, cfg.objective)
        told = Told(a)
        if ask.grad:
            loss, g, grad = problem.value_and_grad(
                ask.thetas[0] if ask.at is None else ask.at,
                seeds,
                scales,
                short[1],
                nom_short,
                ask.lam,
                ask.mu,
            )
            told = Told(a, loss, g, grad)
        state = strat.tell(state, ask, told)
        dt = time.perf_counter() - t1
        if gen == 0 and not history:
            timings["compile"] += dt
        else:
            timings["train"] += dt
        # the slower of the last and the running mean (a hybrid's gradient steps are slower)
        last_gen_s = dt if last_gen_s is None or gen == 0 else max(dt, 0.5 * (last_gen_s + dt))
        feas = a.feasible
        row = {
            "generation": gen,
            "feasible": int(feas.sum()),
            "best_f": float(a.f[feas].min()) if feas.any() else float("nan"),
            "best_rms": float(a.rms[feas].min()) if feas.any() else float("nan"),
            "min_violation": float(a.violation.min()),
            "loss": float("nan") if told.loss is None else told.loss,
            "replayed": replayed,
            "hard": len(hard),
            **strat.describe(state),
            "theta": strat.favourite(state).copy(),
        }
        history.append(row)
        gen += 1
        if gen % cfg.validation.every == 0:
            fav = strat.favourite(state)
            if feas.any():
                best = ask.thetas[np.flatnonzero(feas)[np.argmin(a.f[feas])]]
            else:
                best = fav
            waiting += [(gen, fav.copy(), "favourite"), (gen, best.copy(), "best of generation")]
            # validate now if the next ones would not fit in the block (or nothing is timed)
            if round_s is None or (len(waiting) + 3) * len(vs) > block:
                validate()
        save()
        if pause:
            time.sleep(pause)  # tests: time to kill a run between generations
        if progress is not None:
            left = amount - spent() if kind == "seconds" else None
            total = amount if kind == "generations" else None
            through = validated[-1]["generation"] if validated else 0
            n_feas = int(feas.sum())
            progress(
                gen,
                total,
                {"val": best_val(), "through": through, "left": left, "feasible": n_feas},
            )
    last = waiting[-1][0] if waiting else validated[-1]["generation"] if validated else None
    if gen and last != gen:  # the final favourite is always validated
        waiting.append((gen, strat.favourite(state).copy(), "favourite"))
    if waiting:
        validate()
        save()
    ok = sorted(
        (i for i, v in enumerate(validated) if v["feasible"]), key=lambda i: (validated[i]["f"], i)
    )
    picked, walk, cut = (ok[0] if ok else -1), 1.0, False
    if ok and cfg.validation.screen_seeds:
        t1 = time.perf_counter()
        deadline = None
        if kind == "seconds":  # the test's time kept
            deadline = t1 + amount - spent() - (reserve(0, screen=False) if round_s else 0.0)
        picked, walk, cut = screen(cfg, problem, validated, ok, val_chunk, deadline, screen_calls)
        timings["screen"] = time.perf_counter() - t1
    theta = walked(theta0, validated[picked]["theta"], walk) if picked >= 0 else theta0
    timings["total"] = spent()
    timings = dict(timings)
    return StudyResult(
        theta, picked, gen, history, validated, timings, stopped, resumed_from, val_chunk, walk,
        cut,
    )  # fmt: skip
