"""What the tuner's gradient costs: the augmented Lagrangian of one gain set on S draws,
forward only against ``value_and_grad`` (docs/tuning.md, "Measured"), compile
and run timed separately (``lower(...).compile()``, then the median of ``--repeats`` warm
calls), with the tuner's checkpointing (every step, and blocks of ``--block`` steps, default
~sqrt(steps)); one call on one thread each, as the tuner's gradient step runs.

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
    p.add_argument("--block", type=int, default=None, help="steps per block (~sqrt(n))")
    p.add_argument(
        "--xla",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an XLA compiler option for the gradient program (repeatable)",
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
    rows = []
    opts = dict(kv.split("=", 1) for kv in a.xla)
    for scheme in ["value_and_grad"] if a.skip_forward else ["forward", "value_and_grad"]:
        sim = pb.sim("train", remat=scheme != "forward")
        if a.block is not None and scheme != "forward":
            sim = sim._replace(remat_block=a.block)
        loss = lagrangian_loss(pb.controller, pb.family.structure, sim, pb.space, cfg.objective)

        fn = jax.jit(loss if scheme == "forward" else jax.value_and_grad(loss, has_aux=True))
        t = time.perf_counter()
        exe = fn.lower(*args).compile(compiler_options=opts if scheme != "forward" else None)
        compile_s = time.perf_counter() - t
        times = []
        for _ in range(a.repeats):
            t = time.perf_counter()
            jax.block_until_ready(exe(*args))
            times.append(time.perf_counter() - t)
        rows.append(dict(scheme=scheme, compile_s=round(compile_s, 1),
                         run_s=round(statistics.median(times), 3)))  # fmt: skip
        print(scheme, rows[-1]["compile_s"], rows[-1]["run_s"], flush=True)
    fwd = rows[0]["run_s"]
    for r in rows:
        r["x_forward"] = round(r["run_s"] / fwd, 2)
    print(json.dumps(dict(seeds=S, duration=a.duration, dtype=a.dtype, rows=rows), indent=1))


if __name__ == "__main__":
    main()
