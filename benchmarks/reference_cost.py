"""The cost of a mission per env-step against the helix, alternating the programs in one
process (docs/performance.md, "Reference trajectories"). Single `jaxquad bench` rows move
by up to 2x between calls of the same program on a shared machine; rounds that alternate
the references see the same load, so their ratio is the measurement.

    .venv/bin/python -m benchmarks.reference_cost [--runs 1024] [--steps 2000]
        [--rounds 15] [--reference lemniscate,waypoints,lemniscate_family,waypoints_family]

Each round runs every reference once (``jaxquad.batch.run``, the bench's setup and
missions, :data:`jaxquad.batch.bench.REFERENCES`), in an order rotated by one each round.
Printed per reference: ns per env-step, median and fastest round, and the median over the
rounds of the per-round ratio to the helix of the same round.
"""

from __future__ import annotations

import argparse
import json
import statistics

import jax.numpy as jnp
import numpy as np


def main(argv=None) -> None:
    from jaxquad import batch as engine
    from jaxquad.batch.bench import REFERENCES, setup
    from jaxquad.plant.family import DisturbanceFamily
    from jaxquad.sim.closed_loop import SimConfig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument(
        "--reference", default="lemniscate,waypoints,lemniscate_family,waypoints_family"
    )
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    refs = ["helix"] + [r for r in a.reference.split(",") if r and r != "helix"]
    for r in refs:
        if r not in REFERENCES:
            ap.error(f"--reference: {r!r} is not one of {tuple(REFERENCES)}")
    dt = 1e-3
    cfg = SimConfig(dt=dt, duration=a.steps * dt, windows=((0.0, a.steps * dt),), decimate=0)
    seeds = np.arange(a.runs)
    jobs = {}
    for r in refs:
        ctrl, params, scenario = setup("ptcm", jnp.float32, r)
        kw = dict(cfg=cfg, scenario=scenario, progress=False, dtype=jnp.float32)
        first = engine.run(ctrl, params, None, seeds, family=DisturbanceFamily(), **kw)
        jobs[r] = (ctrl, params, kw)
        print(f"{r}: compiled in {first.info['compile_s']:.1f} s", flush=True)
    ns = {r: [] for r in refs}
    for k in range(a.rounds):
        order = refs[k % len(refs) :] + refs[: k % len(refs)]
        for r in order:
            ctrl, params, kw = jobs[r]
            out = engine.run(ctrl, params, None, seeds, family=DisturbanceFamily(), **kw)
            ns[r].append(out.info["run_s"] / (a.runs * a.steps) * 1e9)
        print(f"round {k + 1}/{a.rounds}: " + ", ".join(f"{r} {ns[r][-1]:.0f}" for r in refs))
    rows = []
    for r in refs:
        ratio = [x / h - 1.0 for x, h in zip(ns[r], ns["helix"], strict=True)]
        rows.append(
            dict(
                reference=r,
                median_ns=statistics.median(ns[r]),
                fastest_ns=min(ns[r]),
                median_round_ratio=statistics.median(ratio),
            )
        )
    print(f"\n{'reference':18s} {'median ns':>10s} {'fastest ns':>11s} {'vs helix (median)':>18s}")
    for row in rows:
        print(
            f"{row['reference']:18s} {row['median_ns']:10.0f} {row['fastest_ns']:11.0f} "
            f"{100 * row['median_round_ratio']:+17.1f} %"
        )
    if a.json:
        with open(a.json, "w") as f:
            json.dump(dict(runs=a.runs, steps=a.steps, rounds=a.rounds, rows=rows, ns=ns), f)


if __name__ == "__main__":
    main()
