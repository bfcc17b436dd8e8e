"""The library side of ``jaxquad report``: prepare DIR, run the missing chunks, then write
``report.json``, ``report.html``, the PNGs and ``config.toml`` (each atomically).

Files in DIR: ``report.html`` (self-contained), ``report.json`` (every number of the page;
``run`` holds what differs between two runs of one report: timings, date, resumed chunks),
``seeds_<set>.csv`` and ``seeds_<set>.parquet`` (the per-seed metrics of each compared
gain set or controller, :func:`jaxquad.tables.write_parquet`), ``ecdf_position.png``,
``ecdf_<window>.png``, ``paired_position.png`` (two sets or more),
``envelope_position.png``, ``envelope_attitude.png``, ``worst_<set>.png``, ``config.toml``
(the resolved config: ``jaxquad report --config DIR/config.toml`` reruns it), ``chunks/``
(what ``--resume`` reads); with ``missions``, ``mission_<label>.png`` and
``missions/<label>/chunks/``.
"""

from __future__ import annotations

import datetime
import json
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from jaxquad.api import make
from jaxquad.batch.results import window_label
from jaxquad.jobs.files import atomic_write, json_safe, png_bytes
from jaxquad.jobs.outdir import prepare_job
from jaxquad.jobs.record import environment
from jaxquad.report import build, figures_mc, html, montecarlo
from jaxquad.report.config import mission_base
from jaxquad.report.sets import entries
from jaxquad.tables import write_parquet

__all__ = ["OWNED", "prepare", "figures", "worst_figures", "write", "run"]

#: files a report owns in DIR besides ``chunks/`` (``--force`` removes these, nothing else)
OWNED = ("report.html", "report.json", "config.toml", "envelope_position.png",
         "envelope_attitude.png")  # fmt: skip
OWNED_GLOBS = ("ecdf_*.png", "worst_*.png", "paired_*.png", "seeds_*.csv", "seeds_*.parquet",
               "mission_*.png", "missions/*/chunks/*.npz")  # fmt: skip


def prepare(out: Path, text: str, force: bool) -> None:
    """Create DIR (and ``chunks/``), drop a previous report's files with ``force``, write
    the resolved ``config.toml``."""
    prepare_job(out, text, force, OWNED, OWNED_GLOBS)


def _healthy_columns(results: dict, windows) -> dict:
    out = {}
    for n, r in results.items():
        ok = ~np.asarray(r["metrics"]["diverged"], bool)
        out[n] = {c: v[ok] for c, v in build.per_seed(r["metrics"], windows).items()}
    return out


def figures(cfg, results: dict) -> dict[str, tuple[bytes, str]]:
    """``{file stem: (png, caption)}`` of the Monte Carlo (the summary's ECDF of the
    position RMS, the ECDFs per window, the paired position RMS, the envelopes), display
    order."""
    sim = cfg.sim_config()
    out = {}
    healthy = _healthy_columns(results, sim.windows)
    fig = figures_mc.position_ecdf_figure(healthy, sim.windows)
    out["ecdf_position"] = (
        png_bytes(fig, dpi=100),
        "Empirical CDF of the 3-D position RMS sqrt(ms_x + ms_y + ms_z) over the healthy seeds, "
        "per window, every compared set on the same seeds.",
    )
    for win in sim.windows:
        lab = window_label(win)
        fig = figures_mc.ecdf_figure(healthy, win)
        out[f"ecdf_{lab}"] = (
            png_bytes(fig, dpi=100),
            f"Empirical CDFs of the key metrics over [{lab.replace('-', ', ')}] s, healthy "
            "seeds; log x-axis where the values span more than a decade.",
        )
    if len(results) > 1:
        first = next(iter(results))
        fig = figures_mc.paired_figure(results, sim.windows[-1], len(sim.windows) - 1)
        out["paired_position"] = (
            png_bytes(fig, dpi=100),
            f"Seed by seed: the 3-D position RMS over [{window_label(sim.windows[-1])}] s of each "
            f"set against {first}'s on the same seed (below the diagonal: lower than {first}), "
            "seeds healthy in both.",
        )
    env = {n: build.envelopes(r) for n, r in results.items()}
    hz = cfg.report.envelope_hz
    for kind in ("position", "attitude"):
        fig = figures_mc.envelope_figure(env, kind)
        out[f"envelope_{kind}"] = (
            png_bytes(fig, dpi=100),
            f"{kind.capitalize()} errors e = X_d - X over time: median and 5-95 % band over every "
            f"healthy seed, traces recorded in the Monte Carlo itself at {hz:g} Hz.",
        )
    return out


def mission_figures(cfg, missions: dict) -> dict[str, tuple[bytes, str]]:
    """``{mission_<label>: (png, caption)}``: the ECDF of the position RMS of every set on
    each mission (the page shows it in that mission's section)."""
    windows = cfg.sim_config().windows
    out = {}
    for label, results in missions.items():
        fig = figures_mc.position_ecdf_figure(_healthy_columns(results, windows), windows)
        fig.suptitle(f"mission {label}")
        out[f"mission_{label}"] = (
            png_bytes(fig, dpi=100),
            f"Mission {label}: empirical CDF of the 3-D position RMS over the healthy seeds, "
            "per window, every compared set on the same seeds.",
        )
    return out


def worst_figures(cfg, results: dict, worst: dict) -> dict[str, tuple[bytes, str]]:
    """``{file stem: (png, caption)}`` of the re-simulated worst seeds, one per set."""
    sim = cfg.sim_config()
    out = {}
    for label in results:
        runs = worst.get(label)
        if runs:
            rms = [w["rmse_pos"] for w in build.worst_list(results[label], cfg.report.worst)]
            fig = figures_mc.worst_figure(label, runs, rms, window_label(sim.windows[-1]))
            out[f"worst_{label}"] = (
                png_bytes(fig, dpi=100),
                f"{label.upper()}: the {len(runs['seeds'])} worst seeds (diverged first, then by "
                f"position RMS over the last window), re-simulated at {cfg.report.worst_hz:g} Hz: "
                "position errors and the disturbance realisation d1..d6 along the trajectory.",
            )
    return out


def write(out: Path, report: dict, images: dict, tables: dict | None = None) -> list[str]:
    """The report's files: the PNGs, ``seeds_<set>.csv`` and ``.parquet`` of ``tables``
    (``{label: Table}``, page order), ``report.json`` and ``report.html``; returns their
    names."""
    report = json_safe(report)  # non-finite: shown as ``-``
    for stem, (png, _) in images.items():
        atomic_write(out / f"{stem}.png", png)
    written = [f"{s}.png" for s in images]
    for i, (label, table) in enumerate((tables or {}).items()):
        table.to_csv(out / f"seeds_{label}.csv")
        meta = {"jaxquad.table": "report.seeds", "jaxquad.set": label, "jaxquad.order": str(i)}
        write_parquet(out / f"seeds_{label}.parquet", table, meta)
        written += [f"seeds_{label}.csv", f"seeds_{label}.parquet"]
    atomic_write(out / "report.json", json.dumps(report, indent=1, allow_nan=False) + "\n")
    atomic_write(out / "report.html", html.render(report, images))
    return [*written, "report.json", "report.html"]


def run(
    cfg, base_cfg, out: Path, text: str, fingerprint: str, progress: bool = True
) -> tuple[list[str], dict]:
    """Run the missing chunks and write every output; returns the files and the timings."""
    t0 = time.perf_counter()
    k = min(cfg.report.worst, cfg.seeds.count)
    names = cfg.controllers if k else ()
    ents = entries(cfg, base_cfg)

    def resimulate(program, seeds):
        t = time.perf_counter()
        runs = montecarlo.worst_runs(cfg, base_cfg, seeds, program.result())
        return runs, time.perf_counter() - t

    # the worst seeds' programs compile in the background, beside the Monte Carlo's (XLA
    # releases the GIL): they need only the number of seeds. Their runs then go beside the
    # Monte Carlo figures, which do not need them. Gain sets: one program, every set's
    # worst seeds as lanes of one re-run.
    compile_pool, run_pool = ThreadPoolExecutor(1), ThreadPoolExecutor(max(len(names), 1))
    try:
        programs = {n: compile_pool.submit(montecarlo.worst_program, cfg, base_cfg, n, k)
                    for n in names}  # fmt: skip
        stats = montecarlo.run_chunks(cfg, base_cfg, out, fingerprint, progress)
        results = montecarlo.collect(cfg, out)
        missions = {}
        for label in cfg.missions or {}:  # the same chunks, seeds and sets on each mission
            mdir = out / "missions" / label
            mbase = mission_base(cfg, base_cfg, label)
            more = montecarlo.run_chunks(cfg, mbase, mdir, fingerprint, progress)
            stats = {k: stats[k] + more[k] for k in stats if k != "env_steps_per_s"}
            stats["env_steps_per_s"] = stats["env_steps"] / max(stats["run_s"], 1e-9)
            missions[label] = montecarlo.collect(cfg, mdir)
        t1 = time.perf_counter()
        runs = [
            run_pool.submit(resimulate, programs[n], {
                lab: montecarlo.worst_seeds(r, k)
                for lab, r in results.items() if r["controller"] == n
            })
            for n in programs
        ]  # fmt: skip
        images = figures(cfg, results)
        # the statistics too, while the worst seeds still run (they do not need them)
        params = {e.label: make(e.controller, config=e.config)[1] for e in ents}
        env = environment()
        command = env.pop("command")
        designs = {e.label: e.config.design.model_dump() for e in ents}
        report = build.report_dict(cfg, base_cfg, results, params, env, text, designs)
        if missions:
            report["missions"] = build.missions_dict(cfg, missions)
            images.update(mission_figures(cfg, missions))
        windows = cfg.sim_config().windows
        tables = {lab: build.seed_table(lab, r, windows) for lab, r in results.items()}
        worst, resim_s = {}, []
        for f in runs:
            w, t = f.result()
            worst.update(w)
            resim_s.append(t)
    finally:
        for pool in (compile_pool, run_pool):
            pool.shutdown(wait=False, cancel_futures=True)
    images.update(worst_figures(cfg, results, worst))
    timing = dict(
        command=command,
        created=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        **stats,
        worst_resim_s=max(resim_s, default=0.0),
    )
    timing["report_s"] = time.perf_counter() - t1
    timing["total_s"] = time.perf_counter() - t0
    report["run"] = timing
    return write(out, report, images, tables), timing
