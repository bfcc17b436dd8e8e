"""The test evaluation: tuned vs base (Table 2) gains on seeds never used for a decision,
nominal and with the disturbance amplitudes x each of ``heldout.scales`` (the same seeds),
with paired bootstrap confidence intervals (:func:`jaxquad.stats.paired_bootstrap`).

``tracking_improvement = 1 - RMS_tuned / RMS_table2`` where ``RMS`` is the root of the mean
over the seeds of ``ms_z + ms_x + ms_y`` over ``heldout.window`` (positive is better);
``chattering_ratio`` u1..u4 is the ratio of the seed-mean chattering indices;
``chattering_ratio_per_seed`` their seed-by-seed ratio (median, p95, max, seeds above 1,
2 and 3). ``startup`` (``heldout.startup_window()``) gives the same chattering numbers and both
position RMS over the start-up window, before ``heldout.window``: reported, not constrained
anywhere. The per-seed numbers behind every summary are written beside it
(``heldout_seeds.csv``).
"""

from __future__ import annotations

import numpy as np

from jaxquad.stats import paired_bootstrap
from jaxquad.tune.objective import POS

__all__ = ["evaluate_heldout", "summarise", "mission_summary", "per_seed_rows", "SEED_COLUMNS"]

SEED_COLUMNS = (
    "scale", "seed", "set", "ms_z", "ms_x", "ms_y",
    "chattering_u1", "chattering_u2", "chattering_u3", "chattering_u4", "diverged",
    "startup_ms_z", "startup_ms_x", "startup_ms_y",
    "startup_chattering_u1", "startup_chattering_u2", "startup_chattering_u3",
    "startup_chattering_u4",
)  # fmt: skip


def evaluate_heldout(cfg, problem, theta, chunk: int | None = None) -> dict:
    """``{scale: (tuned, base)}`` metrics (leaves (S, ...), float64) of the log-gains
    ``theta`` and the base gains on the test seeds, nominal (scale 1) and stressed.
    ``theta = None``: the base gains themselves (both rows)."""
    h = cfg.heldout
    seeds = h.seed_start + np.arange(h.seeds, dtype=np.int32)
    scales = [1.0, *h.scales]
    sd = np.concatenate([seeds] * len(scales))
    sc = np.repeat(np.asarray(scales, np.float64), len(seeds))
    th = problem.theta0 if theta is None else theta
    m, b = problem.forward(np.asarray(th)[None], sd, sc, "heldout", chunk)
    out = {}
    for k, s in enumerate(scales):
        sl = slice(k * len(seeds), (k + 1) * len(seeds))
        tuned = {n: v[0, sl] for n, v in m.items()}
        base = {n: v[sl] for n, v in b.items()}
        out[s] = (base, base) if theta is None else (tuned, base)
    return out


def _section(tuned, base, h, rng) -> dict:
    pos = np.stack([tuned["ms"][:, 0][:, POS].sum(-1), base["ms"][:, 0][:, POS].sum(-1)])
    S = pos.shape[1]

    def impr(i):
        with np.errstate(divide="ignore", invalid="ignore"):
            return 1 - np.sqrt(pos[0, i].mean() / pos[1, i].mean())

    ci, bad = paired_bootstrap(impr, S, h.bootstrap, h.ci, rng)
    mean, per_seed = _chattering(tuned, base, 0)
    return {
        "tracking_improvement": float(impr(np.arange(S))),
        "tracking_improvement_ci": ci,
        "bootstrap_nonfinite": bad,
        "position_rms": {
            "tuned": float(np.sqrt(pos[0].mean())),
            "table2": float(np.sqrt(pos[1].mean())),
        },
        "position_rms_p95": {
            "tuned": float(np.quantile(np.sqrt(pos[0]), 0.95)),
            "table2": float(np.quantile(np.sqrt(pos[1]), 0.95)),
        },
        "chattering_ratio": mean,
        "chattering_ratio_per_seed": per_seed,
        "diverged": {"tuned": int(tuned["diverged"].sum()), "table2": int(base["diverged"].sum())},
        "rms_axis": {
            n: {a: float(np.sqrt(d["ms"][:, 0, i].mean())) for i, a in zip(POS, "zxy", strict=True)}
            for n, d in (("tuned", tuned), ("table2", base))
        },
    }


def _chattering(tuned, base, w: int):
    """Window ``w``'s seed-mean chattering ratio per input and the per-seed ratios' summary."""
    ch = np.stack([tuned["chattering"][:, w], base["chattering"][:, w]])  # (2, S, 4)
    mean = ch.mean(1)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = ch[0] / ch[1]
    per_seed = {}
    for j in range(4):
        rj = r[:, j][np.isfinite(r[:, j])]
        per_seed[f"u{j + 1}"] = None if rj.size == 0 else {
            "median": float(np.median(rj)),
            "p95": float(np.quantile(rj, 0.95)),
            "max": float(rj.max()),
            "seeds_above_1": int(np.sum(rj > 1)),
            "seeds_above_2": int(np.sum(rj > 2)),
            "seeds_above_3": int(np.sum(rj > 3)),
        }  # fmt: skip
    ratio = {
        f"u{j + 1}": float(mean[0, j] / mean[1, j]) if mean[1, j] > 0 else float("nan")
        for j in range(4)
    }
    return ratio, per_seed


def _startup(tuned, base, window) -> dict:
    """The start-up window's (index 1) chattering and position RMS, tuned and base."""
    ratio, per_seed = _chattering(tuned, base, 1)
    rms = {
        n: float(np.sqrt(d["ms"][:, 1][:, POS].sum(-1).mean()))
        for n, d in (("tuned", tuned), ("table2", base))
    }
    return {
        "window": list(window),
        "position_rms": rms,
        "chattering_ratio": ratio,
        "chattering_ratio_per_seed": per_seed,
    }


def summarise(cfg, evals: dict) -> dict:
    """``heldout.json``: the nominal section at the top level, ``stressed`` per scale."""
    h = cfg.heldout
    rng = np.random.default_rng(cfg.seed)
    scales = list(evals)

    window = h.startup_window()

    def section(s):
        out = _section(*evals[s], h, rng)
        if window:
            out["startup"] = _startup(*evals[s], window)
        return out

    top = section(scales[0])
    out = {
        "seeds": [h.seed_start, h.seed_start + h.seeds],
        "n_seeds": h.seeds,
        "duration": h.duration,
        "window": list(h.window),
        "ci_level": h.ci,
        **top,
        "stressed": {f"x{s:g}": section(s) for s in scales[1:]},
    }
    return out


def mission_summary(cfg, evals: dict) -> dict:
    """``heldout.json`` ``missions.<label>``: :func:`summarise`'s sections of a test
    mission (the seeds, horizon and interval level are the top level's)."""
    drop = ("seeds", "n_seeds", "duration", "window", "ci_level")
    return {k: v for k, v in summarise(cfg, evals).items() if k not in drop}


def per_seed_rows(cfg, evals: dict) -> list[list]:
    """Rows of ``heldout_seeds.csv`` (:data:`SEED_COLUMNS`): every test seed, scale and set."""
    h = cfg.heldout
    seeds = h.seed_start + np.arange(h.seeds)
    rows, window = [], h.startup_window()
    for s, pair in evals.items():
        for name, d in zip(("tuned", "table2"), pair, strict=True):
            ms, ch = d["ms"][:, 0], d["chattering"][:, 0]
            nan = np.full((len(seeds), 7), np.nan)
            st = np.c_[d["ms"][:, 1][:, POS], d["chattering"][:, 1]] if window else nan
            for k, seed in enumerate(seeds):
                dv = int(bool(d["diverged"][k]))
                rows.append([s, int(seed), name, *ms[k, POS], *ch[k], dv, *st[k]])
    return rows
