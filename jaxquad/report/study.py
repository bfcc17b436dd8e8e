"""The library side of ``jaxquad report``: prepare DIR, run the missing chunks, then write
``report.json``, ``report.html``, the PNGs and ``config.toml`` (each atomically).

Files in DIR: ``report.html`` (self-contained), ``report.json`` (every number of the page;
``run`` holds what differs between two runs of one report: timings, date, resumed chunks),
``ecdf_<window>.png``, ``envelope_position.png``, ``envelope_attitude.png``,
``worst_<controller>.png``, ``config.toml`` (the resolved config: ``jaxquad report --config
DIR/config.toml`` reruns it), ``chunks/`` (what ``--resume`` reads).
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

__all__ = ["OWNED", "prepare", "figures", "worst_figures", "write", "run"]

#: files a report owns in DIR besides ``chunks/`` (``--force`` removes these, nothing else)
OWNED = ("report.html", "report.json", "config.toml", "envelope_position.png",
         "envelope_attitude.png")  # fmt: skip
OWNED_GLOBS = ("ecdf_*.png", "worst_*.png")


def prepare(out: Path, text: str, force: bool) -> None:
    """Create DIR (and ``chunks/``), drop a previous report's files with ``force``, write
    the resolved ``config.toml``."""
    prepare_job(out, text, force, OWNED, OWNED_GLOBS)


def figures(cfg, results: dict) -> dict[str, tuple[bytes, str]]:
    """``{file stem: (png, caption)}`` of the Monte Carlo (ECDFs, envelopes), display order."""
    sim = cfg.sim_config()
    out = {}
    healthy = {}
    for n, r in results.items():
        ok = ~np.asarray(r["metrics"]["diverged"], bool)
        healthy[n] = {c: v[ok] for c, v in build.per_seed(r["metrics"], sim.windows).items()}
    for win in sim.windows:
        lab = window_label(win)
        fig = figures_mc.ecdf_figure(healthy, win)
        out[f"ecdf_{lab}"] = (
            png_bytes(fig, dpi=100),
            f"Empirical CDFs of the key metrics over [{lab.replace('-', ', ')}] s, healthy "
            "seeds; log x-axis where the values span more than a decade.",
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


def worst_figures(cfg, results: dict, worst: dict) -> dict[str, tuple[bytes, str]]:
    """``{file stem: (png, caption)}`` of the re-simulated worst seeds, one per controller."""
    sim = cfg.sim_config()
    out = {}
    for name, runs in worst.items():
        if runs:
            rms = [w["rmse_pos"] for w in build.worst_list(results[name], cfg.report.worst)]
            fig = figures_mc.worst_figure(name, runs, rms, window_label(sim.windows[-1]))
            out[f"worst_{name}"] = (
                png_bytes(fig, dpi=100),
                f"{name.upper()}: the {len(runs['seeds'])} worst seeds (diverged first, then by "
                f"position RMS over the last window), re-simulated at {cfg.report.worst_hz:g} Hz: "
                "position errors and the disturbance realisation d1..d6 along the trajectory.",
            )
    return out


def write(out: Path, report: dict, images: dict) -> list[str]:
    report = json_safe(report)  # non-finite: shown as ``-``
    for stem, (png, _) in images.items():
        atomic_write(out / f"{stem}.png", png)
    atomic_write(out / "report.json", json.dumps(report, indent=1, allow_nan=False) + "\n")
    atomic_write(out / "report.html", html.render(report, images))
    return [*(f"{s}.png" for s in images), "report.json", "report.html"]


def run(
    cfg, base_cfg, out: Path, text: str, fingerprint: str, progress: bool = True
) -> tuple[list[str], dict]:
    """Run the missing chunks and write every output; returns the files and the timings."""
    t0 = time.perf_counter()
    k = min(cfg.report.worst, cfg.seeds.count)
    names = cfg.controllers if k else ()

    def resimulate(name, program, seeds):
        t = time.perf_counter()
        runs = montecarlo.worst_runs(cfg, base_cfg, name, seeds, program.result())
        return runs, time.perf_counter() - t

    # the worst seeds' programs compile in the background, beside the Monte Carlo's (XLA
    # releases the GIL): they need only the number of seeds. Their runs then go beside the
    # Monte Carlo figures, which do not need them.
    compile_pool, run_pool = ThreadPoolExecutor(1), ThreadPoolExecutor(max(len(names), 1))
    try:
        programs = {n: compile_pool.submit(montecarlo.worst_program, cfg, base_cfg, n, k)
                    for n in names}  # fmt: skip
        stats = montecarlo.run_chunks(cfg, base_cfg, out, fingerprint, progress)
        results = montecarlo.collect(cfg, out)
        t1 = time.perf_counter()
        runs = {n: run_pool.submit(resimulate, n, programs[n], montecarlo.worst_seeds(r, k))
                for n, r in results.items() if n in programs}  # fmt: skip
        images = figures(cfg, results)
        # the statistics too, while the worst seeds still run (they do not need them)
        params = {n: make(n, config=base_cfg)[1] for n in results}
        env = environment()
        command = env.pop("command")
        report = build.report_dict(cfg, base_cfg, results, params, env, text)
        worst = {n: f.result() for n, f in runs.items()}
    finally:
        for pool in (compile_pool, run_pool):
            pool.shutdown(wait=False, cancel_futures=True)
    images.update(worst_figures(cfg, results, {n: w[0] for n, w in worst.items()}))
    timing = dict(
        command=command,
        created=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        **stats,
        worst_resim_s=max((w[1] for w in worst.values()), default=0.0),
    )
    timing["report_s"] = time.perf_counter() - t1
    timing["total_s"] = time.perf_counter() - t0
    report["run"] = timing
    return write(out, report, images), timing
