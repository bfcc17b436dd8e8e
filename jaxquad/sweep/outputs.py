"""Files of ``jaxquad sweep``: the resolved ``config.toml`` (and its fingerprint),
``results.csv`` (one row per controller x point x seed), ``summary.csv`` (per controller x
point), ``manifest.json`` and the plots (:mod:`jaxquad.sweep.plots`). All written
atomically (temporary file in the same folder, then ``os.replace``)."""

from __future__ import annotations

import hashlib
import json
import math
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np

from jaxquad.batch.results import STATS, columns
from jaxquad.batch.table import Table
from jaxquad.files import write_json
from jaxquad.sweep.run import chunk_path, read_chunk

__all__ = ["resolved", "to_toml", "fingerprint", "results_table", "summary_table", "wilson"]

_Z95 = 1.959963984540054


def _drop_none(x):
    if isinstance(x, dict):
        return {k: _drop_none(v) for k, v in x.items() if v is not None}
    if isinstance(x, list):
        return [_drop_none(v) for v in x]
    return x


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
    return _drop_none(d)


def _val(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf") if v == v else "nan"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_val(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_val(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def to_toml(d: dict, prefix: str = "") -> str:
    """A small TOML writer for :func:`resolved` (tables, arrays of tables, scalars, lists)."""
    simple, tables, arrays = [], [], []
    for k, v in d.items():
        if isinstance(v, dict):
            tables.append((k, v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            arrays.append((k, v))
        elif not (isinstance(v, list) and not v and k == "parameters"):
            simple.append(f"{k} = {_val(v)}")
    out = "\n".join(simple) + ("\n" if simple else "")
    for k, v in tables:
        name = f"{prefix}{k}"
        inner = to_toml(v, name + ".")
        out += f"\n[{name}]\n{inner}" if any(not isinstance(x, dict) for x in v.values()) else inner
    for k, v in arrays:
        for item in v:
            out += f"\n[[{prefix}{k}]]\n" + "".join(f"{kk} = {_val(x)}\n" for kk, x in item.items())
    return out


def fingerprint(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:16]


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


def wilson(k: np.ndarray, n: np.ndarray, z: float = _Z95) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval of a binomial proportion ``k / n`` (default 95 %)."""
    k, n = np.asarray(k, float), np.asarray(n, float)
    p = k / n
    denom = 1 + z**2 / n
    center = (p + z**2 / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return np.clip(center - half, 0, 1), np.clip(center + half, 0, 1)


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


def _git_revision() -> str | None:
    root = Path(__file__).resolve().parents[2]
    try:
        r = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        )
        return r.stdout.strip() or None if r.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def environment() -> dict:
    """The command line, jaxquad / jax / numpy / python versions, platform, device, device
    count, process count and git revision (what a manifest or report records)."""
    import jax

    import jaxquad

    dev = jax.devices()[0]
    return dict(
        command=" ".join(["jaxquad", *sys.argv[1:]]) if sys.argv else "",
        jaxquad=jaxquad.__version__,
        jax=jax.__version__,
        numpy=np.__version__,
        python=platform.python_version(),
        platform=dev.platform,
        device=getattr(dev, "device_kind", str(dev)),
        n_local_devices=jax.local_device_count(),
        process_count=jax.process_count(),
        git_revision=_git_revision(),
    )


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
    """Write ``results.csv`` (rows of ``chunk_ids``), ``manifest.json`` and, when every
    chunk of the sweep is in, ``summary.csv`` and the figures. Returns the files written."""
    from jaxquad.sweep import plots

    ids = sorted(chunk_ids)
    res = results_table(cfg, space, plan, out, ids)
    res.to_csv(out / "results.csv")
    written = ["results.csv"]
    complete = ids == list(range(plan.n_chunks))
    if complete:
        summ = summary_table(res, space.names)
        summ.to_csv(out / "summary.csv")
        written += ["summary.csv", *plots.figures(out, cfg, space, summ)]
    extra = dict(extra, complete=complete, chunks_in_results=len(ids), rows=len(res))
    write_json(out / "manifest.json", manifest(cfg, plan, extra))
    return [*written, "manifest.json"]
