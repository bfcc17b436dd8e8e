"""Files of ``jaxquad sweep``: the resolved ``config.toml`` (written by
:func:`jaxquad.jobs.to_toml`, fingerprinted by :func:`jaxquad.jobs.fingerprint`),
``results.csv`` (one row per controller x point x seed) and ``results.parquet`` (the same
table, typed: :mod:`jaxquad.tables`), ``summary.csv`` (per controller x point),
``manifest.json`` and the plots (:mod:`jaxquad.sweep.plots`). All written
atomically (temporary file in the same folder, then ``os.replace``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxquad.batch.results import STATS, columns
from jaxquad.batch.table import Table
from jaxquad.jobs.chunks import chunk_path, read_chunk
from jaxquad.jobs.files import write_json
from jaxquad.jobs.record import drop_none, environment
from jaxquad.stats import wilson
from jaxquad.tables import write_parquet

__all__ = ["resolved", "results_table", "summary_table", "manifest", "finish"]


def resolved(cfg, base_cfg, chunk: int) -> dict:
    """The sweep config with every default filled in, seeds as ``{start, count}``, the
    chunk size, the windows and the merged base inline (no file references)."""
    d = cfg.model_dump(exclude={"base_config", "gains", "base"})
    d["chunk"] = chunk
    d["sim"]["windows"] = [list(w) for w in cfg.sim_config().windows]
    d["parameters"] = [
        {k: v for k, v in p.items() if v is not None and not (k == "log" and v is False)}
        for p in d["parameters"]
    ]
    from jaxquad.config import parse_config

    base = parse_config(base_cfg.model_dump()).model_dump()  # validated: defaults as floats
    base.pop("sim")
    d["base"] = base
    return drop_none(d)


def results_table(cfg, space, plan, out: Path, chunk_ids=None) -> Table:
    """Rows of the chunks ``chunk_ids`` (default all) on disk, in chunk order: controller,
    point, the point's parameter values, seed, every metric column."""
    ids = range(plan.n_chunks) if chunk_ids is None else sorted(chunk_ids)
    parts = []
    windows = cfg.sim_config().windows
    for c in ids:
        z = read_chunk(chunk_path(out, c))
        n_p, n_s = len(z["points"]), len(z["seeds"])
        metrics = {
            k[2:]: v.reshape((n_p * n_s, *v.shape[2:])) for k, v in z.items() if k[:2] == "m_"
        }
        seeds = np.tile(z["seeds"].astype(np.int64), n_p)
        cols, _ = columns((), seeds, np.zeros(n_p * n_s, np.int64), metrics, windows)
        del cols["gain_index"], cols["seed"]
        point = np.repeat(z["points"].astype(np.int64), n_s)
        head = {"controller": np.full(n_p * n_s, str(z["controller"])), "point": point}
        head.update({name: space.values[point, j] for j, name in enumerate(space.names)})
        head["seed"] = seeds
        parts.append({**head, **cols})
    if not parts:
        return Table({})
    return Table({k: np.concatenate([p[k] for p in parts]) for k in parts[0]})


def summary_table(res: Table, names) -> Table:
    """Per (controller, point): parameter values, ``n_seeds``, ``n_diverged``,
    ``diverged_frac`` with its Wilson 95 % interval (``diverged_lo``, ``diverged_hi``) and,
    over the healthy seeds, ``<metric>:mean|median|p95|max`` (max = worst) of every
    windowed metric. Never NaN: with no healthy seed a statistic is ``+inf``."""
    d = res.data
    metrics = [c for c in res.columns if "@" in c and not c.startswith("samples")]
    key = np.char.add(np.char.add(d["controller"], ":"), d["point"].astype(str))
    _, first, inv = np.unique(key, return_index=True, return_inverse=True)
    order = np.argsort(first)  # groups in table order
    cols: dict[str, list] = {c: [] for c in ("controller", "point", *names)}
    cols.update(n_seeds=[], n_diverged=[], diverged_frac=[])
    stats = {f"{m}:{s}": [] for m in metrics for s in STATS}
    div = d["diverged"]
    for g in order:
        sel = inv == g
        i = first[g]
        for c in ("controller", "point", *names):
            cols[c].append(d[c][i])
        n, k = int(sel.sum()), int((sel & div).sum())
        cols["n_seeds"].append(n)
        cols["n_diverged"].append(k)
        cols["diverged_frac"].append(k / n)
        for m in metrics:
            v = d[m][sel & ~div].astype(np.float64)
            v = v[np.isfinite(v)]
            vals = (
                [v.mean(), np.median(v), np.quantile(v, 0.95), v.max()] if v.size else [np.inf] * 4
            )
            for s, x in zip(STATS, vals, strict=True):
                stats[f"{m}:{s}"].append(x)
    out = {c: np.asarray(v) for c, v in cols.items()}
    out["diverged_lo"], out["diverged_hi"] = wilson(out["n_diverged"], out["n_seeds"])
    out.update({c: np.asarray(v, np.float64) for c, v in stats.items()})
    return Table(out)


def manifest(cfg, plan, extra: dict) -> dict:
    """Versions, device, dtype, git revision, the command, sizes and timings."""
    return dict(
        **environment(),
        dtype=cfg.sim.dtype,
        controllers=list(plan.controllers),
        n_points=plan.n_points,
        n_seeds=plan.n_seeds,
        chunk=plan.chunk,
        n_chunks=plan.n_chunks,
        steps_per_run=cfg.sim_config().n_steps,
        **extra,
    )


def finish(out: Path, cfg, space, plan, chunk_ids, extra: dict) -> list[str]:
    """Write ``results.csv`` and ``results.parquet`` (rows of ``chunk_ids``),
    ``manifest.json`` and, when every
    chunk of the sweep is in, ``summary.csv`` and the figures. Returns the files written."""
    from jaxquad.sweep import plots

    ids = sorted(chunk_ids)
    res = results_table(cfg, space, plan, out, ids)
    res.to_csv(out / "results.csv")
    write_parquet(out / "results.parquet", res, {"jaxquad.table": "sweep.results"})
    written = ["results.csv", "results.parquet"]
    complete = ids == list(range(plan.n_chunks))
    if complete:
        summ = summary_table(res, space.names)
        summ.to_csv(out / "summary.csv")
        written += ["summary.csv", *plots.figures(out, cfg, space, summ)]
    extra = dict(extra, complete=complete, chunks_in_results=len(ids), rows=len(res))
    write_json(out / "manifest.json", manifest(cfg, plan, extra))
    return [*written, "manifest.json"]
