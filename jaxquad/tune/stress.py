"""The robustness screen at selection (``validation.stress``).

Validation ranks the candidate sets on the nominal family; a set can rank first and still
sit close to a stability margin, so that a somewhat harsher disturbance (or a rare seed of
the nominal family) makes it burst into chattering or diverge. The screen rolls the
candidates, best validation loss first, and the base gains out on ``stress.seeds`` seeds
of :meth:`~jaxquad.tune.config.TuneConfig.stress_family` over the validation horizon and
window. A set passes when it diverges on at most ``max_extra_diverged`` more stressed seeds
than the base gains and, on every stressed seed neither diverges on, its chattering index
of u_j is within ``max_chattering_seed_j`` x the base gains' on that seed. The first set
that passes is the result (the base gains if none does).

Candidates go in chunks of ``stress.chunk`` sets with the base gains as set 0 of every
chunk (one compiled program; in the lanes layout a lane's numbers do not depend on the
other lanes), and the screen stops at the first chunk with a pass.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import jaxquad as jq
from jaxquad.tune.problem import Problem

__all__ = ["enabled", "screen"]


def enabled(cfg) -> bool:
    return cfg.validation.stress.seeds > 0


def _verdict(chattering, diverged, st) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(passed (G-1,), extra_diverged (G-1,), worst_ratio (G-1, 4))`` of sets 1.. against
    set 0 (the base) from ``chattering`` (G, S, 4) and ``diverged`` (G, S): divergences
    beyond the base's (negative: fewer), and per input the worst ratio to the base's index
    over the seeds neither diverged on (x / 0 is inf, 0 / 0 is 1: no chattering in both)."""
    ch, dv = np.asarray(chattering, np.float64), np.asarray(diverged, bool)
    extra = dv[1:].sum(1) - dv[0].sum()
    both = ~(dv[1:] | dv[0])  # (G-1, S) seeds neither diverged on
    with np.errstate(divide="ignore", invalid="ignore"):  # x / 0: inf, and 0 / 0 is 1
        ratio = np.where(ch[0] > 0, ch[1:] / ch[0], np.where(ch[1:] > 0, np.inf, 1.0))
    ratio = np.where(both[..., None], ratio, 0.0)
    worst = ratio.max(1) if ratio.shape[1] else np.zeros((len(ch) - 1, 4))
    limit = np.broadcast_to(np.asarray(st.max_chattering_seed, np.float64), (4,))
    passed = (extra <= st.max_extra_diverged) & np.all(worst <= limit, 1)
    return passed, extra, worst


def screen(cfg, problem: Problem, thetas: np.ndarray, val: np.ndarray) -> tuple[int, dict]:
    """``(index, info)``: the row of ``thetas`` (M, n) that passes the screen first in the
    order of the validation losses ``val`` (M,) (lowest first; rows with a non-finite loss
    are not candidates, a repeated row is screened once), -1 if none; and ``info`` for
    ``stress.json`` (the family, the base gains' divergences, and per screened candidate,
    in that order, its extra divergences and worst per-seed chattering ratios)."""
    order = np.argsort(val, kind="stable")
    order = order[np.isfinite(val[order])]
    # an iterate validated twice (a line search that stood still) is screened once
    order = order[np.sort(np.unique(thetas[order], axis=0, return_index=True)[1])]
    i, info = _first_pass(cfg, problem, thetas[order])
    return (int(order[i]) if i >= 0 else -1), info


def _first_pass(cfg, problem: Problem, thetas: np.ndarray) -> tuple[int, dict]:
    """The first row of ``thetas`` (in order) that passes, -1 if none, and ``info``."""
    st = cfg.validation.stress
    family = cfg.stress_family()
    seeds = jnp.asarray(np.arange(st.seed_start, st.seed_start + st.seeds, dtype=np.int32))

    def f(theta, seeds, params, scenario):  # the base gains exactly, then the candidates
        cand = problem.space.from_log(theta, params.gains)
        g = jax.tree.map(lambda b, c: jnp.concatenate([b[None], c]), params.gains, cand)
        m = jq.evaluate(
            problem.controller, params, scenario, seeds, g, family=family, cfg=problem.val_sim
        )
        return m["chattering"][:, :, 0], m["diverged"]

    f = jax.jit(f)
    info = dict(
        seeds=[int(st.seed_start), int(st.seed_start + st.seeds)],
        scale=st.scale,
        family_overrides=dict(st.family),
        max_chattering_seed=st.max_chattering_seed,
        max_extra_diverged=st.max_extra_diverged,
        candidates=[],
        passed=-1,
    )
    for c in range(0, len(thetas), st.chunk):
        rows = thetas[c : c + st.chunk]
        pad = np.concatenate([rows, np.repeat(rows[-1:], st.chunk - len(rows), 0)])
        x = jnp.asarray(pad, problem.dtype)
        ch, dv = f(x, seeds, problem.params, problem.scenario)
        passed, extra, worst = _verdict(ch, dv, st)
        info["base_diverged"] = int(np.asarray(dv)[0].sum())
        for i in range(len(rows)):
            info["candidates"].append(
                dict(
                    passed=bool(passed[i]),
                    extra_diverged=int(extra[i]),
                    worst_chattering_ratio=[float(w) for w in worst[i]],
                )
            )
        hit = np.flatnonzero(passed[: len(rows)])
        if hit.size:
            info["passed"] = c + int(hit[0])
            return c + int(hit[0]), info
    return -1, info
