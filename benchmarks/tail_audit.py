"""The stressed tail of tuned gain sets: how often each run's pick breaks on many stressed
draws, against Table 2 on the same draws (docs/tuning.md, "The x 1.2 tail against Table 2's
own"). A *break* is a draw on which the set diverges, or chatters more than
``objective.max_seed_ratio`` x Table 2's on a constrained input where Table 2 did not
diverge (:func:`jaxquad.tune.objective.draw_failures` of the one set). Table 2 is
*unhealthy* on a draw where it diverges or chatters above 3x its own median over the
draws on a constrained input.

    .venv/bin/python -m benchmarks.tail_audit DIR [DIR ...] [--seeds 1024]
        [--start 1400000] [--scale 1.2] [--walk 1,0.9,0.8]

``DIR``: ``jaxquad tune`` output folders of one problem (the first one's ``config.toml`` is
used for all). The default seeds are validation-split seeds in no split of the tuner: an
audit, never the test seeds. The pick is flown as the tuner returned it (walked back by its
screen, ``study.json`` ``picked_walk``); ``--walk t,...`` also flies it walked back toward
Table 2, ``theta0 + t (theta - theta0)`` in log-gains. The tuner's XLA options and compilation
cache, so the numbers are the CLI's.
"""

from __future__ import annotations

import argparse
import csv
import json
import pickle
import time
from pathlib import Path

import numpy as np


def _pick(run: Path) -> tuple[dict, float]:
    """The picked validated set and how far the screen walked it back (``picked_walk``)."""
    rows = list(csv.DictReader((run / "validation.csv").open()))
    k = [i for i, r in enumerate(rows) if r["picked"] in ("1", "True", "true")]
    if not k:
        raise SystemExit(f"{run}: no picked set in validation.csv (the base gains were kept)")
    study = json.loads((run / "study.json").read_text())
    walk = study.get("picked_walk") or 1.0
    return pickle.loads((run / "checkpoint.pkl").read_bytes())["validated"][k[0]], walk


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--seeds", type=int, default=1024)
    p.add_argument("--start", type=int, default=1_400_000)
    p.add_argument("--scale", type=float, default=1.2)
    p.add_argument("--walk", default="1", help="comma-separated t (1: the picks themselves)")
    a = p.parse_args()

    from jaxquad.cli import env

    env.default_xla_flags()
    env.compile_cache()
    from jaxquad.tune.config import load_tune_config
    from jaxquad.tune.objective import draw_failures
    from jaxquad.tune.problem import make_problem

    cfg = load_tune_config(a.runs[0] / "config.toml")
    env.enable_x64(cfg.dtype)
    pb = make_problem(cfg)
    walk = [float(t) for t in a.walk.split(",")]
    picks = [_pick(r) for r in a.runs]
    labels, thetas = [], []
    for r, (v, w) in zip(a.runs, picks, strict=True):
        for t in walk:  # relative to the pick as the tuner returned it (walked back by w)
            labels.append((str(r), t, v["generation"], 1e3 * v["rms"]))
            thetas.append(pb.theta0 + t * w * (np.asarray(v["theta"]) - pb.theta0))
    seeds = (a.start + np.arange(a.seeds)).astype(np.int32)
    t0 = time.perf_counter()
    m, b = pb.forward(np.stack(thetas), seeds, np.full(a.seeds, a.scale), "validation", 104)
    ch0 = b["chattering"][:, 0][:, list(cfg.constrained_inputs)]
    bd = b["diverged"] > 0
    unhealthy = bd | (ch0 > 3 * np.median(ch0, 0)).any(-1)
    rows = []
    for k, (run, t, gen, rms) in enumerate(labels):
        dv = m["diverged"][k] > 0
        brk = draw_failures({n: v[k : k + 1] for n, v in m.items()}, b, cfg.objective) > 0
        rows.append(
            dict(
                run=run,
                t=t,
                generation=gen,
                validation_rms_mm=round(rms, 3),
                breaks=int(brk.sum()),
                diverged=int(dv.sum()),
                breaks_where_table2_healthy=int((brk & ~unhealthy).sum()),
                clean_64_probability=round((1 - brk.mean()) ** 64, 3),
                break_seeds=[int(s) for s in seeds[brk]],
            )  # fmt: skip
        )
        print(f"{run} t={t:g}: breaks {rows[-1]['breaks']} (diverged {rows[-1]['diverged']})")
    out = dict(
        seeds=[a.start, a.start + a.seeds], scale=a.scale, duration=cfg.validation.duration,
        table2_diverged=int(bd.sum()), table2_unhealthy=int(unhealthy.sum()),
        seconds=round(time.perf_counter() - t0, 1), rows=rows,
    )  # fmt: skip
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
