"""Seconds per tuner iteration, gradient cost as a multiple of the forward pass, and peak RSS
(issue #10): one start, S seeds x T s, the loss of a tuning config, reverse mode with nested
(sqrt T) checkpointing; optionally forward mode (jax.jacfwd over the n log-gains).

    python benchmarks/tune_gradient_cost.py sweeps/tune_lambda_gamma.toml --seeds 64 --duration 20
    python benchmarks/tune_gradient_cost.py sweeps/tune_lambda_gamma.toml --seeds 256 --duration 80

Run one size per process: the peak RSS (``ru_maxrss``) is the process's.
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxquad.config.schema import read_toml
from jaxquad.tune import make_problem, objective, parse_tune_config


def timed(f, *a, repeats=2):
    """(compile seconds, best run seconds) of a jitted ``f``; ``repeats=0``: one call,
    compiled ahead (``lower().compile()``) so the run is timed alone."""
    if repeats == 0:
        t0 = time.perf_counter()
        g = f.lower(*a).compile()
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        jax.block_until_ready(g(*a))
        return first, time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(f(*a))
    first = time.perf_counter() - t0
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*a))
        best = min(best, time.perf_counter() - t0)
    return first - best, best  # ~compile, run


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("config")
    ap.add_argument("--seeds", type=int, default=64)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--forward-mode", action="store_true")
    ap.add_argument("--repeats", type=int, default=1, help="0: one timed call after compiling")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    raw = read_toml(a.config)
    T = a.duration
    raw["train"] = {**raw.get("train", {}), "duration": T, "window": [T / 2, T], "seeds": a.seeds}
    cfg = parse_tune_config(raw)
    pb = make_problem(cfg)
    p, sc = pb.params, pb.scenario
    th = jnp.asarray(pb.space.to_log(p.gains)[None], pb.dtype)
    seeds = jnp.arange(cfg.train.seed_start, cfg.train.seed_start + a.seeds, dtype=jnp.int32)
    loss = lambda t: objective(pb, p, sc, t, seeds)[0]  # noqa: E731
    res = dict(seeds=a.seeds, duration=T, n=pb.space.size, remat_block=pb.sim.remat_block)
    res["forward_compile_s"], res["forward_s"] = timed(jax.jit(loss), th, repeats=a.repeats)
    vg = jax.jit(jax.value_and_grad(loss))
    res["grad_compile_s"], res["grad_s"] = timed(vg, th, repeats=a.repeats)
    res["grad_over_forward"] = res["grad_s"] / res["forward_s"]
    if a.forward_mode:
        jf = jax.jit(jax.jacfwd(loss))
        res["jacfwd_compile_s"], res["jacfwd_s"] = timed(jf, th, repeats=a.repeats)
    res["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(res, indent=1))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(res, fh, indent=1)


if __name__ == "__main__":
    main()
