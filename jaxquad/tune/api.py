"""One call for the whole tuning workflow: :func:`tune` (what ``jaxquad tune`` and the
notebooks run): the study (strategy, validation, pick), the outputs, the test evaluation
of tuned vs base gains."""

from __future__ import annotations

import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from jaxquad.config.schema import design_changes
from jaxquad.tune.config import mission_config

__all__ = ["TuneOutcome", "tune", "HISTORY_FIXED", "VALIDATION_FIXED"]

HISTORY_FIXED = ("generation", "feasible", "best_f", "best_rms", "min_violation", "loss")
VALIDATION_FIXED = (
    "generation", "source", "f", "rms", "ratio_u1", "ratio_u2", "ratio_u3", "ratio_u4",
    "stressed_worst_u1", "stressed_worst_u2", "stressed_worst_u3", "stressed_worst_u4",
    "diverged", "violation", "feasible",
)  # fmt: skip
#: validation.csv: the validated numbers, the verdicts, the screen's, then the gains
VALIDATION_COLUMNS = (
    *VALIDATION_FIXED, "picked", "fails",
    "screen_passed", "screen_diverged", "screen_ratio_u2", "screen_ratio_u3", "screen_ratio_u4",
    "screen_worst_u2", "screen_worst_u3", "screen_worst_u4", "screen_fails", "screen_t",
)  # fmt: skip


class TuneOutcome(NamedTuple):
    gains: object  # tuned gains (the controller's gains NamedTuple)
    base: object  # the base (Table 2 unless base_config) gains
    result: object  # jaxquad.tune.study.StudyResult
    heldout: dict | None  # heldout.json's content (None if heldout.seeds = 0)
    heldout_metrics: dict | None  # {scale: (tuned, base) per-seed metrics}
    problem: object  # jaxquad.tune.problem.Problem
    mission_metrics: dict | None = None  # {mission: {scale: (tuned, base)}} (heldout.missions)


def tune(cfg, out: str | Path | None = None, *, resume: bool = False, progress=None, started=None):
    """Run the tuning of a :class:`~jaxquad.tune.config.TuneConfig`; returns a
    :class:`TuneOutcome`.

    With ``out`` (a directory) write ``gains.toml``, ``history.csv``, ``validation.csv``,
    ``timings.csv``, ``progress.png``, ``heldout.json``, ``heldout_seeds.csv``,
    ``heldout.png`` (with ``heldout.missions``: ``heldout_missions.csv`` and
    ``heldout_<mission>.png``) and the checkpoint there (``resume`` continues from
    ``out/checkpoint.pkl``); with ``out=None`` nothing is written. ``progress(gen, total,
    info)`` is called once per generation. ``started``: the ``time.perf_counter()`` the
    wall-clock budget counts from (default: now; the CLI passes its own start).
    """
    started = time.perf_counter() if started is None else started
    from jaxquad.tune import heldout
    from jaxquad.tune.config import missions
    from jaxquad.tune.problem import make_problem, mission_problem
    from jaxquad.tune.study import run_study

    out = Path(out) if out is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    problem = make_problem(cfg)
    res = run_study(cfg, problem, out, resume=resume, progress=progress, started=started)
    base = problem.params.gains
    theta = None if res.picked < 0 else res.theta
    tuned = (
        base if theta is None else problem.space.from_log(np.asarray(theta, problem.dtype), base)
    )
    summary = evals = by_mission = None
    if cfg.heldout.seeds:
        t0 = time.perf_counter()
        chunk = res.chunk  # the validation program's: compiled already
        evals = heldout.evaluate_heldout(cfg, problem, theta, chunk)
        summary = heldout.summarise(cfg, evals)
        by_mission = {
            label: heldout.evaluate_heldout(
                cfg, mission_problem(problem, ref, f"heldout.missions.{label}"), theta, chunk
            )
            for label, ref in missions(cfg).items()
        }
        if by_mission:
            summary["missions"] = {
                m: heldout.mission_summary(cfg, e) for m, e in by_mission.items()
            }
        res.timings["test"] = time.perf_counter() - t0
    if out is not None:
        write_outputs(cfg, out, problem, res, tuned, summary, evals, by_mission)
    return TuneOutcome(tuned, base, res, summary, evals, problem, by_mission or None)


def write_outputs(cfg, out: Path, problem, res, tuned, summary, evals, by_mission=None) -> None:
    from jaxquad.tune import heldout, outputs

    space = problem.space
    names = space.names
    if res.picked >= 0:
        v = res.validated[res.picked]
        header = (
            f"jaxquad tune ({cfg.controller}, {cfg.method}, {res.generations} generations): "
            f"generation {v['generation']} ({v['source']}), validation position RMS "
            f"{1e3 * v['rms']:.3f} mm, feasible"
        )
        if res.walk != 1:
            header += f"; walked back to t = {res.walk:g} toward the base gains (the screen)"
    else:
        header = f"jaxquad tune ({cfg.controller}, {cfg.method}): "
        header += "no set was feasible on validation: base gains"
    design = design_changes(mission_config(cfg, None))  # fly the gains with their design
    gains = outputs.gains_toml(cfg.controller, tuned, header, design)
    outputs.atomic_write(out / "gains.toml", gains)
    extra = sorted({k for h in res.history for k in h} - set(HISTORY_FIXED) - {"theta"})
    cols = (*HISTORY_FIXED, *extra, *names)
    rows = [
        [h[c] for c in HISTORY_FIXED] + [h.get(k, float("nan")) for k in extra]
        + list(np.exp(h["theta"]))
        for h in res.history
    ]  # fmt: skip
    outputs.write_table(out / "history.csv", cols, rows, "tune.history")
    vrows = []
    for i, v in enumerate(res.validated):
        row = [v[c] for c in VALIDATION_FIXED]
        sc = v.get("screen")
        scr = [-1, -1, *[float("nan")] * 6, "", float("nan")]
        if sc is not None:
            scr = [int(sc["passed"]), sc["diverged"], *sc["ratio"][1:], *sc["worst"][1:]]
            scr += [sc["fails"], sc["t"]]
        vrows.append(row + [i == res.picked, v["fails"], *scr, *np.exp(v["theta"])])
    outputs.write_table(
        out / "validation.csv",
        (*VALIDATION_COLUMNS, *names),
        vrows,
        "tune.validation",
        flags=("feasible", "picked"),
    )
    t = res.timings
    phases = ("compile", "train", "validation", "screen", "test", "total")
    trows = [[k, float(t[k])] for k in phases if k in t]
    outputs.write_csv(out / "timings.csv", ("phase", "seconds"), trows)
    study = {
        "method": cfg.method,
        "budget": cfg.budget,
        "generations": res.generations,
        "stopped": res.stopped,
        "resumed_from": res.resumed_from,
        "generations_run": res.generations - (res.resumed_from or 0),
        "validated": len(res.validated),
        "picked": None if res.picked < 0 else res.validated[res.picked]["generation"],
        "picked_source": None if res.picked < 0 else res.validated[res.picked]["source"],
        "picked_walk": None if res.picked < 0 else res.walk,
        "screened": sum("screen" in v for v in res.validated),
        "screen_cut": res.screen_cut,
    }
    outputs.write_json(out / "study.json", study)
    if res.history:
        tol = 1 + cfg.objective.tolerance
        limit = {u: tol for u in cfg.objective.constrained}
        outputs.progress_figure(
            out / "progress.png", res.history, res.validated, space, problem.theta0, limit,
            res.picked, res.walk,
        )  # fmt: skip
    if summary is not None:
        outputs.write_json(out / "heldout.json", summary)
        outputs.write_table(
            out / "heldout_seeds.csv",
            heldout.SEED_COLUMNS,
            heldout.per_seed_rows(cfg, evals),
            "tune.heldout_seeds",
            flags=("diverged",),
        )
        outputs.heldout_figure(out / "heldout.png", evals, summary)
    if by_mission:
        rows = [
            [label, *row]
            for label, e in by_mission.items()
            for row in heldout.per_seed_rows(cfg, e)
        ]
        outputs.write_table(
            out / "heldout_missions.csv",
            ("mission", *heldout.SEED_COLUMNS),
            rows,
            "tune.heldout_missions",
            flags=("diverged",),
        )
        for label, e in by_mission.items():
            sec = {**summary, **summary["missions"][label]}
            outputs.heldout_figure(out / f"heldout_{label}.png", e, sec, mission=label)
