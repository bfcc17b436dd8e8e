"""Held-out evaluation: tuned vs base (Table 2) gains on seeds never used for training or
validation, over the full horizon, with paired bootstrap confidence intervals.

``tracking_improvement = 1 - RMS_tuned / RMS_table2`` where ``RMS`` is the root of the mean
over held-out seeds of ``ms_x + ms_y + ms_z`` over ``heldout.window`` (an RMS ratio; positive
is better). The same ratio is reported for each loss term (``1 - term_tuned / term_table2``).
"""

from __future__ import annotations

import numpy as np

import jaxquad as jq
from jaxquad.tune.loss import POS, TERMS, loss_terms

__all__ = ["evaluate_heldout", "summarise"]


def evaluate_heldout(cfg, problem, gains_list, progress=None) -> dict:
    """Metrics (G, S, ...) as NumPy of the gain sets ``gains_list`` on the held-out seeds,
    in chunks of ``heldout.chunk`` seeds (one compiled program)."""
    h = cfg.heldout
    T = h.duration
    windows = ((0.0, T), tuple(h.window)) if tuple(h.window) != (0.0, T) else ((0.0, T),)
    sim = jq.SimConfig(dt=cfg.train.dt, duration=T, windows=windows)
    seeds = np.arange(h.seed_start, h.seed_start + h.seeds, dtype=np.int32)
    gains = jq.stack_gains(gains_list)
    parts = []
    for c in range(0, len(seeds), h.chunk):
        chunk = seeds[c : c + h.chunk]
        pad = np.concatenate([chunk, np.full(h.chunk - len(chunk), chunk[-1], np.int32)])
        m = jq.evaluate(
            problem.controller,
            problem.params,
            problem.scenario,
            pad,
            gains,
            family=problem.family,
            cfg=sim,
        )
        parts.append(
            {k: np.asarray(v, np.float64)[:, : len(chunk)] for k, v in m._asdict().items()}
        )
        if progress is not None:
            progress(c + len(chunk), len(seeds))
    out = {k: np.concatenate([p[k] for p in parts], 1) for k in parts[0]}
    out["seeds"] = seeds
    out["windows"] = windows
    return out


def _ci(stat, n, B, ci, rng):
    idx = rng.integers(0, n, size=(B, n))
    boots = np.array([stat(i) for i in idx])
    boots = boots[np.isfinite(boots)]
    if boots.size == 0:
        return [float("nan"), float("nan")]
    a = (1 - ci) / 2
    return [float(np.quantile(boots, a)), float(np.quantile(boots, 1 - a))]


def summarise(cfg, problem, m: dict, names=("tuned", "table2")) -> dict:
    """``heldout.json``: improvement with its bootstrap CI, per-term improvements,
    chattering ratios u1..u4 (of the seed means, and their spread seed by seed), divergence
    counts, per-axis RMS per window."""
    h, S = cfg.heldout, m["ms"].shape[1]
    w = len(m["windows"]) - 1  # the tracking window
    pos_ms = m["ms"][:, :, w][..., POS].sum(-1)  # (2, S)
    rng = np.random.default_rng(cfg.seed)

    def impr(i, a=pos_ms):
        return 1 - np.sqrt(a[0, i].mean() / a[1, i].mean())

    terms = {k: np.asarray(v) for k, v in loss_terms(_per_seed(m), problem.weights, w).items()}
    per_term = {}
    for t in (*TERMS, "total"):
        pair = terms[t].reshape(2, S)
        den = pair[1].mean()
        ratio = lambda i, p=pair: 1 - p[0, i].mean() / p[1, i].mean()  # noqa: E731
        val = 1 - pair[0].mean() / den if den > 0 else float("nan")
        per_term[t] = {
            "tuned": float(pair[0].mean()),
            "table2": float(pair[1].mean()),
            "improvement": float(val),
            "ci": _ci(ratio, S, h.bootstrap, h.ci, rng) if den > 0 else [float("nan")] * 2,
        }
    chat = m["chattering"][:, :, w].mean(1)  # (2, 4)
    rms = {}
    for j, (t0, t1) in enumerate(m["windows"]):
        rms[f"{t0:g}-{t1:g}"] = {
            n: {a: float(np.sqrt(m["ms"][g, :, j, i].mean())) for i, a in enumerate(jq.AXES)}
            for g, n in enumerate(names)
        }
    chat_all = {
        f"{t0:g}-{t1:g}": {
            n: {f"u{i + 1}": float(m["chattering"][g, :, j, i].mean()) for i in range(4)}
            for g, n in enumerate(names)
        }
        for j, (t0, t1) in enumerate(m["windows"])
    }
    return {
        "seeds": [int(m["seeds"][0]), int(m["seeds"][-1]) + 1],
        "n_seeds": int(S),
        "duration": h.duration,
        "window": list(m["windows"][w]),
        "tracking_improvement": float(impr(np.arange(S))),
        "tracking_improvement_ci": _ci(impr, S, h.bootstrap, h.ci, rng),
        "ci_level": h.ci,
        "position_rms": {n: float(np.sqrt(pos_ms[g].mean())) for g, n in enumerate(names)},
        "loss_terms": per_term,
        "chattering_ratio": {
            f"u{i + 1}": float(chat[0, i] / chat[1, i]) if chat[1, i] > 0 else float("nan")
            for i in range(4)
        },
        "chattering_ratio_per_seed": _per_seed_ratio(m["chattering"][:, :, w]),
        "diverged": {n: int(m["diverged"][g].sum()) for g, n in enumerate(names)},
        "rms": rms,
        "chattering": chat_all,
    }


def _per_seed_ratio(chattering) -> dict:
    """Per input, the distribution over held-out seeds of tuned / Table 2 chattering index
    on the same seed (``chattering`` (2, S, 4)): median, P95, worst, and how many seeds are
    above 1 and above 2. A seed-mean ratio is dominated by its worst seeds; this shows them."""
    with np.errstate(divide="ignore", invalid="ignore"):
        r = chattering[0] / chattering[1]  # (S, 4)
    out = {}
    for i in range(4):
        ri = r[:, i][np.isfinite(r[:, i])]
        if ri.size == 0:
            out[f"u{i + 1}"] = None
            continue
        out[f"u{i + 1}"] = {
            "median": float(np.median(ri)),
            "p95": float(np.quantile(ri, 0.95)),
            "max": float(ri.max()),
            "seeds_above_1": int(np.sum(ri > 1)),
            "seeds_above_2": int(np.sum(ri > 2)),
        }
    return out


def _per_seed(m):
    """Metrics (2, S, ...) -> (2 S, 1, ...): loss_terms' seed mean becomes per seed."""
    return {
        k: v.reshape((-1, 1, *v.shape[2:]))
        for k, v in m.items()
        if k in ("ms", "effort", "du_ms", "chattering", "divergence_penalty")
    }
