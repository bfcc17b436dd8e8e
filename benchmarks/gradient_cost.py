"""What the tuner's gradient costs: the augmented Lagrangian of one gain set on S draws,
forward only against ``value_and_grad`` (docs/tuning.md, "Measured"), compile
and run timed separately (``lower(...).compile()``, then ``--repeats`` rounds of warm calls,
each round calling every program once in turn, so that the machine's slow and fast phases
fall on all of them; the ratio is the median of the rounds' ratios), with the tuner's
checkpointing (every step, and blocks of ``--block`` steps: by default the tuner's choice,
none at 64 draws x 20 s, ``Problem.sim``); one call
on one thread each, as the tuner's gradient step runs. ``--variant K=V[,K=V]`` adds a
gradient program compiled with those XLA options (repeatable), timed in the same rounds;
the keys ``remat_block`` (0: no block checkpoints) and ``remat`` (0: no per-step checkpoints)
set its checkpointing instead. Each program's temporary memory (XLA's memory analysis) is
printed with its compile time.

    .venv/bin/python -m benchmarks.gradient_cost [--seeds 64] [--duration 20] [--dtype float32]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=64)
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--block", type=int, default=None, help="steps per block (default: the tuner's)")
    p.add_argument(
        "--xla",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an XLA compiler option for the gradient program (repeatable)",
    )
    p.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="K=V[,K=V]",
        help="one more gradient program with these XLA options (repeatable)",
    )
    p.add_argument(
        "--max-gib",
        type=float,
        default=12.0,
        help="do not run a program whose temporaries exceed this",
    )
    p.add_argument("--skip-forward", action="store_true")
    a = p.parse_args()
    if a.dtype == "float64":
        jax.config.update("jax_enable_x64", True)

    from jaxquad.tune.config import load_tune_config
    from jaxquad.tune.problem import lagrangian_loss, make_problem

    window = [a.duration / 2, a.duration]
    cfg = load_tune_config(
        None, {"dtype": a.dtype, "train": {"duration": a.duration, "window": window}}
    )
    pb = make_problem(cfg)
    S = a.seeds
    seeds = np.arange(1000, 1000 + S, dtype=np.int32)
    scales = np.where(np.arange(S) % 2 == 0, 1.0, 1.2)
    nominal = scales == 1.0
    _, base = pb.forward(np.zeros((0, pb.space.size)), seeds, scales)
    dt = pb.dtype
    args = (
        jnp.asarray(pb.theta0, dt), pb.params, pb.scenario, pb.family.ranges(dt),
        jnp.asarray(seeds), jnp.asarray(scales, dt),
        {"chattering": jnp.asarray(base["chattering"], dt)}, jnp.asarray(nominal),
        jnp.zeros(4, dt), jnp.asarray(1.0, dt),
    )  # fmt: skip
    opts = dict(kv.split("=", 1) for kv in a.xla)
    programs = [] if a.skip_forward else [("forward", None)]
    programs += [("value_and_grad", opts)]
    programs += [(f"value_and_grad {v}", {**opts, **dict(kv.split("=", 1) for kv in v.split(","))})
                 for v in a.variant]  # fmt: skip
    rows, exes = [], []
    for name, o in programs:
        forward = name == "forward"
        o = dict(o or {})
        block, remat = o.pop("remat_block", a.block), o.pop("remat", "1") != "0"
        sim = pb.sim("train", remat=not forward, lanes=S)
        if not forward:
            sim = sim._replace(
                remat=remat, remat_block=sim.remat_block if block is None else int(block)
            )
        loss = lagrangian_loss(pb.controller, pb.family.structure, sim, pb.space, cfg.objective)
        fn = jax.jit(loss if forward else jax.value_and_grad(loss, has_aux=True))
        t = time.perf_counter()
        exes.append(fn.lower(*args).compile(compiler_options=o or None))
        temp = exes[-1].memory_analysis().temp_size_in_bytes / 2**30
        r = dict(scheme=name, compile_s=round(time.perf_counter() - t, 1), temp_gib=round(temp, 2))
        rows.append(r)
        print(name, f"compiled in {r['compile_s']} s, temporaries {r['temp_gib']} GiB", flush=True)
        if temp > a.max_gib:  # compiled and measured, not run
            rows.pop(), exes.pop()
            print(name, "not run: temporaries above --max-gib", flush=True)
    times = [[] for _ in exes]
    for _ in range(a.repeats):  # interleaved rounds
        for k, exe in enumerate(exes):
            t = time.perf_counter()
            jax.block_until_ready(exe(*args))
            times[k].append(time.perf_counter() - t)
        print("round", [round(ts[-1], 3) for ts in times], flush=True)
    for r, ts in zip(rows, times, strict=True):
        r["run_s"] = round(statistics.median(ts), 3)
        r["x_forward"] = round(statistics.median(np.divide(ts, times[0])), 2)
    print(json.dumps(dict(seeds=S, duration=a.duration, dtype=a.dtype, rows=rows), indent=1))


if __name__ == "__main__":
    main()
