"""One call for the whole tuning workflow: :func:`tune` (what ``jaxquad tune`` and the
notebooks run). Tune (gradient or random search), write the outputs, evaluate tuned vs base
gains on the held-out seeds."""

from __future__ import annotations

import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

__all__ = ["TuneOutcome", "tune"]


class TuneOutcome(NamedTuple):
    gains: object  # tuned gains (the controller's gains NamedTuple)
    base: object  # the starting (Table 2 unless base_config) gains
    result: object  # jaxquad.tune.loop.TuneResult (history rows, winning start, timings)
    heldout: dict | None  # heldout.json's content (None if heldout.seeds = 0)
    heldout_metrics: dict | None  # per-seed metrics (2, S, ...) of tuned and base
    problem: object  # jaxquad.tune.problem.Problem


def tune(cfg, out: str | Path | None = None, *, resume: bool = False, progress=None):
    """Run the tuning of a :class:`~jaxquad.tune.config.TuneConfig` and return a
    :class:`TuneOutcome`.

    With ``out`` (a directory), write ``gains.toml``, ``history.csv``, ``timings.csv``,
    ``loss.png``, ``heldout.json``, ``heldout.png`` (``stress.json`` with
    ``validation.stress``) and the checkpoints there (``resume``
    continues from ``out/checkpoint.npz``); with ``out=None`` nothing is written and the
    gradient loop keeps no checkpoint. ``progress(it, n, loss, val)`` is called once per
    iteration (per chunk in random search).
    """
    from jaxquad.tune import heldout, outputs
    from jaxquad.tune.loop import run_gradient
    from jaxquad.tune.problem import make_problem
    from jaxquad.tune.search import run_random

    out = Path(out) if out is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    problem = make_problem(cfg)
    hist = None
    if out is not None:
        hist = lambda cols, rows: outputs.write_csv(out / "history.csv", cols, rows)  # noqa: E731
    if cfg.method == "gradient":
        res = run_gradient(cfg, problem, out, resume=resume, progress=progress, on_rows=hist)
    else:
        res = run_random(cfg, problem, progress=progress)
    base = problem.params.gains
    if np.array_equal(res.theta, problem.space.to_log(base)):
        tuned = base  # the base gains themselves: exp(log(x)) is not x in float32
    else:
        tuned = problem.space.from_log(np.asarray(res.theta, problem.dtype), base)
    summary = m = None
    if cfg.heldout.seeds:
        t0 = time.perf_counter()
        m = heldout.evaluate_heldout(cfg, problem, [tuned, base])
        summary = heldout.summarise(cfg, problem, m)
        summary["seconds"] = time.perf_counter() - t0
    if out is not None:
        hist(res.columns, res.rows)
        header = f"jaxquad tune ({cfg.controller}, {cfg.method}): "
        st = res.stress
        if st is not None and st["passed"] >= 0:
            header += f"start {res.start}, candidate {st['passed'] + 1} by validation loss, "
            header += "the first to pass validation.stress"
        elif st is not None and np.isfinite(res.val_loss).any():
            header += "no candidate passed validation.stress: base gains"
        elif np.isfinite(res.val_loss).any():
            val = float(np.min(res.val_loss))
            header += f"start {res.start}, validation loss {val:.6g}"
        else:
            header += "no set met validation's limits (or all diverged): base gains"
        outputs.atomic_write(out / "gains.toml", outputs.gains_toml(cfg.controller, tuned, header))
        outputs.write_csv(out / "timings.csv", ("iteration", "seconds"), res.timings)
        if len(res.rows):
            base_vals = np.exp(problem.space.to_log(base))
            names = problem.space.names
            outputs.loss_figure(out / "loss.png", res.columns, res.rows, names, base_vals)
        if res.stress is not None:
            outputs.write_json(out / "stress.json", res.stress)
        if summary is not None:
            outputs.write_json(out / "heldout.json", summary)
            outputs.heldout_figure(out / "heldout.png", m, summary)
    return TuneOutcome(tuned, base, res, summary, m, problem)
