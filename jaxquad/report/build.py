"""The numbers of ``jaxquad report``: the Monte Carlo results -> the ``report.json`` dict
(every number the HTML shows; :mod:`jaxquad.report.html` renders its table cells from it),
and the figures' inputs.

Per compared set (a gain set of one controller, or a controller) and window, over the
healthy seeds (a diverged run is a counted, flagged row, its partial metrics left out of
the summaries): per-axis RMS and max error, the 3-D position RMS ``sqrt(ms_z + ms_x +
ms_y)``, the chattering index (total variation / window, per input), the control effort
(integral of u^2), the Eq. 10 saturated steps, each as mean, median, P95, P99 and worst
with bootstrap intervals (:mod:`jaxquad.stats`); the divergence rate with its Wilson
interval. Every set after the first is compared with the first on the same seeds
(``compare``): the paired differences of every statistic over the seeds healthy in both,
with paired bootstrap intervals, the per-seed win rate, and the difference of the
divergence rates (Newcombe's paired interval).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxquad import stats
from jaxquad.batch.results import INPUTS, column_name, columns, window_label
from jaxquad.batch.table import Table
from jaxquad.control.params import AXES
from jaxquad.report.montecarlo import position_rms, worst_seeds

__all__ = [
    "METRICS", "HEADLINE", "per_seed", "summarise", "compare", "envelopes", "seed_table",
    "report_dict",
]  # fmt: skip

#: (metric, labels, description) rows of the summary tables
METRICS = (
    ("rmse", ("pos",), "3-D position RMS error"),
    ("rmse", AXES, "RMS tracking error"),
    ("max_abs", AXES, "max |tracking error|"),
    ("chattering", INPUTS, "chattering index (TV / window)"),
    ("effort", INPUTS, "control effort, integral of u^2"),
    ("saturated_steps", (None,), "Eq. 10 arcsin saturated"),
)
#: the summary block's rows, over the last window: (metric, label, statistics)
HEADLINE = (
    ("rmse", "pos", ("mean", "p95", "worst")),
    ("chattering", "u2", ("mean",)),
    ("chattering", "u3", ("mean",)),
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


def summarise(res: dict, windows, pres, boots: dict | None = None) -> dict:
    """One set: ``divergence`` and ``windows[label][column] = stats.describe(...)``.
    ``boots``, if given, receives each column's bootstrap statistics (reused by
    :func:`compare`)."""
    m = res["metrics"]
    healthy = ~np.asarray(m["diverged"], bool)
    cols = per_seed(m, windows)
    n = int(healthy.sum())
    counts = stats.bootstrap_counts(n, pres.bootstrap, pres.rng_seed) if n else None
    out = {"divergence": stats.divergence(m["diverged"], m["t_diverged"], pres.ci)}
    out["windows"] = {}
    for w in windows:
        lab = window_label(w)
        out["windows"][lab] = {}
        for c, v in cols.items():
            if not c.endswith("@" + lab):
                continue
            b = stats.bootstrap_stats(v[healthy], counts) if n else None
            if boots is not None and b is not None:
                boots[c] = b
            out["windows"][lab][c] = stats.describe(v[healthy], counts, pres.ci, boots=b)
    return out


def compare(a: dict, b: dict, windows, pres, boots: tuple[dict, dict] = ({}, {})) -> dict:
    """Set ``b`` against the baseline ``a`` (:func:`jaxquad.report.montecarlo.collect`
    entries, the same seeds): the divergence rates' paired difference
    (:func:`stats.paired_rate_difference`, over every seed) and, over the seeds healthy in
    both (``n_common``), every summary column's :func:`stats.paired_difference` (resamples
    of those seeds: :func:`stats.bootstrap_counts` with ``report.rng_seed``, the same as
    the sets' own summaries when no seed diverged, whose bootstrap statistics ``boots``
    are then reused)."""
    if not np.array_equal(a["seeds"], b["seeds"]):
        raise ValueError("compare: the sets ran on different seeds")
    da = np.asarray(a["metrics"]["diverged"], bool)
    db = np.asarray(b["metrics"]["diverged"], bool)
    both = ~da & ~db
    n = int(both.sum())
    reuse = n == int((~da).sum()) == int((~db).sum())
    counts = stats.bootstrap_counts(n, pres.bootstrap, pres.rng_seed) if n else None
    ca, cb = per_seed(a["metrics"], windows), per_seed(b["metrics"], windows)
    out = {"n_common": n, "divergence": stats.paired_rate_difference(da, db, pres.ci)}
    out["windows"] = {}
    for w in windows:
        lab = window_label(w)
        out["windows"][lab] = {
            c: stats.paired_difference(
                ca[c][both], cb[c][both], counts, pres.ci,
                boots=(boots[0][c], boots[1][c]) if reuse and c in boots[0] else None,
            )
            for c in ca
            if c.endswith("@" + lab)
        }  # fmt: skip
    return out


def seed_table(label: str, res: dict, windows) -> Table:
    """The per-seed table of one set (``seeds_<label>.csv`` / ``.parquet``): ``set``,
    ``controller``, ``seed``, the 3-D position RMS ``rmse_pos@<window>``, every metric
    column (``rmse_x@10-80``, ... as the sweep's ``results.csv``), ``diverged``,
    ``t_diverged``."""
    m, seeds = res["metrics"], res["seeds"].astype(np.int64)
    n = len(seeds)
    cols, _ = columns((), seeds, np.zeros(n, np.int64), m, windows)
    del cols["gain_index"], cols["seed"]
    pos = position_rms(m)
    head = {"set": np.full(n, label), "controller": np.full(n, res["controller"]), "seed": seeds}
    head.update({column_name("rmse", w, "pos"): pos[:, i] for i, w in enumerate(windows)})
    return Table({**head, **cols})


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


def sets_and_compare(cfg, results: dict) -> tuple[dict, dict]:
    """``report.json``'s ``sets`` (each set's controller and :func:`summarise`) and
    ``compare`` (each later set against the first, :func:`compare`) of ``results``."""
    windows = cfg.sim_config().windows
    sets, boots = {}, {}
    for label, res in results.items():
        boots[label] = {}
        sets[label] = {"controller": res["controller"]}
        sets[label].update(summarise(res, windows, cfg.report, boots[label]))
    first, *rest = results
    compared = {
        lab: {"baseline": first}
        | compare(results[first], results[lab], windows, cfg.report, (boots[first], boots[lab]))
        for lab in rest
    }
    return sets, compared


def missions_dict(cfg, missions: dict) -> dict:
    """``report.json``'s ``missions``: per mission label its ``[reference]`` table and the
    sets' summaries and paired comparisons on it (:func:`sets_and_compare`)."""
    out = {}
    for label, results in missions.items():
        sets, compared = sets_and_compare(cfg, results)
        out[label] = {"reference": cfg.missions[label], "sets": sets, "compare": compared}
    return out


def report_dict(cfg, base_cfg, results: dict, params: dict, env: dict, text: str, designs: dict):
    """``report.json`` but for its last key, ``run`` (what differs between two runs of one
    report: timings, date; the rest is bit-identical), which the caller adds once the run is
    over. ``results``: :func:`montecarlo.collect` (one entry per compared set, the first the
    baseline); ``params``: each set's params; ``env``: :func:`jaxquad.jobs.environment`;
    ``text``: the resolved config TOML; ``designs``: each set's ``[design]`` fields (a tuned
    set flies the design it was tuned with)."""
    sim = cfg.sim_config()
    family = cfg.disturbance_family()
    sets, compared = sets_and_compare(cfg, results)
    for label, res in results.items():
        sets[label]["worst"] = worst_list(res, cfg.report.worst)
        sets[label]["envelope_seeds"] = int((~np.asarray(res["metrics"]["diverged"], bool)).sum())
    labels = list(results)
    windows = [window_label(w) for w in sim.windows]
    note = "" if len(windows) > 1 else f"T = {sim.duration:g} s <= 10 s: only the window [0, T]"
    if cfg.sets:
        title = f"{cfg.controllers[0].upper()} gain sets: {' vs '.join(labels)}"
    else:
        title = " vs ".join(c.upper() for c in cfg.controllers)
    return {
        "title": f"jaxquad Monte Carlo report: {title}",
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
            "paired": "differences over the seeds healthy in both sets, paired bootstrap; win "
            "rate = share of seeds where the set is lower (ties half); divergence: Newcombe",
        },
        "headline": {
            "window": windows[-1],
            "rows": [
                {"column": column_name(m, sim.windows[-1], lab), "stats": list(st)}
                for m, lab, st in HEADLINE
            ],
        },
        "gains": {label: _gains(p) for label, p in params.items()},
        "design": designs,
        "software": env,
        "sets": sets,
        "compare": compared,
    }
