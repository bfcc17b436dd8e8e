"""The numbers of ``jaxquad report``: the Monte Carlo results -> the ``report.json`` dict
(every number the HTML shows; :mod:`jaxquad.report.html` renders its table cells from it),
and the figures' inputs.

Per controller and window, over the healthy seeds (a diverged run is a counted, flagged row,
its partial metrics left out of the summaries): per-axis RMS and max error, the 3-D position
RMS ``sqrt(ms_z + ms_x + ms_y)``, the chattering index (total variation / window, per
input), the control effort (integral of u^2), the Eq. 10 saturated steps, each as mean,
median, P95, P99 and worst with bootstrap intervals (:mod:`jaxquad.stats`); the
divergence rate with its Wilson interval.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxquad import stats
from jaxquad.batch.results import INPUTS, column_name, window_label
from jaxquad.control.params import AXES
from jaxquad.report.montecarlo import position_rms, worst_seeds

__all__ = ["METRICS", "per_seed", "summarise", "envelopes", "report_dict"]

#: (metric, labels, description) rows of the summary tables
METRICS = (
    ("rmse", ("pos",), "3-D position RMS error"),
    ("rmse", AXES, "RMS tracking error"),
    ("max_abs", AXES, "max |tracking error|"),
    ("chattering", INPUTS, "chattering index (TV / window)"),
    ("effort", INPUTS, "control effort, integral of u^2"),
    ("saturated_steps", (None,), "Eq. 10 arcsin saturated"),
)


def unit(metric: str, label: str | None) -> str:
    """The unit of a summary row (errors: m or rad; u1 is a force, u2..u4 torques)."""
    if metric == "saturated_steps":
        return "steps"
    if metric in ("rmse", "max_abs"):
        return "rad" if label in ("phi", "theta", "psi") else "m"
    if metric == "chattering":
        return "N/s" if label == "u1" else "N m/s"
    return "N^2 s" if label == "u1" else "(N m)^2 s"


def per_seed(metrics: dict, windows) -> dict[str, np.ndarray]:
    """The summary's columns (``rmse_x@10-80``, ...) per seed, from the raw metrics."""
    cols = {}
    pos = position_rms(metrics)
    for w, win in enumerate(windows):
        for metric, labels, _ in METRICS:
            for lab in labels:
                if metric == "rmse" and lab == "pos":
                    v = pos[:, w]
                elif lab is None:
                    v = metrics[metric][:, w]
                else:
                    v = metrics[metric][
                        :, w, (AXES if metric in ("rmse", "max_abs") else INPUTS).index(lab)
                    ]
                cols[column_name(metric, win, lab)] = np.asarray(v, np.float64)
    return cols


def summarise(res: dict, windows, pres) -> dict:
    """One controller: ``divergence`` and ``windows[label][column] = stats.describe(...)``."""
    m = res["metrics"]
    healthy = ~np.asarray(m["diverged"], bool)
    cols = per_seed(m, windows)
    n = int(healthy.sum())
    counts = stats.bootstrap_counts(n, pres.bootstrap, pres.rng_seed) if n else None
    out = {"divergence": stats.divergence(m["diverged"], m["t_diverged"], pres.ci)}
    out["windows"] = {
        window_label(w): {
            c: stats.describe(v[healthy], counts, pres.ci)
            for c, v in cols.items()
            if c.endswith("@" + window_label(w))
        }
        for w in windows
    }
    return out


def envelopes(res: dict) -> tuple:
    """``(t, q05, q50, q95)`` of the error traces over the healthy seeds, (T, 6) each."""
    healthy = ~np.asarray(res["metrics"]["diverged"], bool)
    e = res["e"][healthy]
    if e.shape[0] == 0:
        nan = np.full(res["e"].shape[1:], np.nan)
        return res["t"], nan, nan, nan
    q = np.quantile(e, [0.05, 0.5, 0.95], axis=0)
    return res["t"], q[0], q[1], q[2]


def _gains(params) -> dict:
    return {
        f: np.asarray(getattr(params.gains, f), np.float64).tolist() for f in params.gains._fields
    }


def worst_list(res: dict, k: int) -> list[dict]:
    """The ``k`` worst seeds (:func:`montecarlo.worst_seeds`) with their position RMS over
    the last window and divergence."""
    m, where = res["metrics"], {int(s): i for i, s in enumerate(res["seeds"])}
    rms = position_rms(m)[:, -1]
    out = []
    for seed in worst_seeds(res, k):
        i = where[seed]
        div = bool(m["diverged"][i])
        t = float(m["t_diverged"][i]) if div else None
        out.append(dict(seed=seed, rmse_pos=float(rms[i]), diverged=div, t_diverged=t))
    return out


def report_dict(cfg, base_cfg, results: dict, params: dict, env: dict, text: str):
    """``report.json`` but for its last key, ``run`` (what differs between two runs of one
    report: timings, date; the rest is bit-identical), which the caller adds once the run is
    over. ``results``: :func:`montecarlo.collect`; ``params``: the controllers' params;
    ``env``: :func:`jaxquad.jobs.environment`; ``text``: the resolved config TOML."""
    sim = cfg.sim_config()
    family = cfg.disturbance_family()
    controllers = {}
    for name, res in results.items():
        s = summarise(res, sim.windows, cfg.report)
        s["worst"] = worst_list(res, cfg.report.worst)
        s["envelope_seeds"] = int((~np.asarray(res["metrics"]["diverged"], bool)).sum())
        controllers[name] = s
    windows = [window_label(w) for w in sim.windows]
    note = "" if len(windows) > 1 else f"T = {sim.duration:g} s <= 10 s: only the window [0, T]"
    return {
        "title": f"jaxquad Monte Carlo report: {' vs '.join(c.upper() for c in cfg.controllers)}",
        "reproduce": {
            "command": "jaxquad report --config config.toml --out NEW_DIR",
            "config_toml": text,
        },
        "scenario": {
            "duration": sim.duration,
            "dt": sim.dt,
            "steps": round(sim.duration / sim.dt),
            "windows": windows,
            "windows_note": note,
            "max_position_error": sim.max_position_error,
            "family": {
                k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(family).items()
            },
            "plant": base_cfg.plant.model_dump(),
            "reference": base_cfg.reference.model_dump(),
            "envelope_hz": cfg.report.envelope_hz,
            "worst_hz": cfg.report.worst_hz,
        },
        "seeds": {"start": cfg.seeds.start, "count": cfg.seeds.count, "chunk": cfg.chunk},
        "dtype": cfg.sim.dtype,
        "statistics": {
            "bootstrap": cfg.report.bootstrap,
            "ci": cfg.report.ci,
            "rng_seed": cfg.report.rng_seed,
            "quantiles": "inverted CDF (an observed value)",
            "over": "healthy (non-diverged) seeds",
        },
        "gains": {name: _gains(p) for name, p in params.items()},
        "software": env,
        "controllers": controllers,
    }
