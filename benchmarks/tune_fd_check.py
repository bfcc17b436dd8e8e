"""Issue #10's correctness check at full size: on a 2-s horizon in float64, the reverse-mode
gradient of the tuning loss w.r.t. every PTCM log-gain (42 entries: lam, gamma_f, gamma_g,
gamma_eta, gamma_alpha, gamma_mu, N) against central finite differences at h = 1e-5..1e-7,
and the step-checkpointed, nested-checkpointed and plain (no remat) gradients against each
other. (tests/test_tune.py asserts the same on 0.3 s, which CI can afford.)

    python benchmarks/tune_fd_check.py --duration 2 --seeds 2
"""

from __future__ import annotations

import argparse
import json
import time

import jax

jax.config.update("jax_enable_x64", True)  # a benchmark entry point: float64 on purpose

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxquad.tune import make_problem, objective, parse_tune_config  # noqa: E402

FIELDS = ("lam", "gamma_f", "gamma_g", "gamma_eta", "gamma_alpha", "gamma_mu", "N")


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--steps", type=float, nargs="+", default=[1e-5, 1e-6, 1e-7])
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    T = a.duration
    grads, t_grad = {}, {}
    for name, block in (("nested", None), ("step", 0), ("plain", -1)):
        train = dict(duration=T, window=[T / 2, T], seeds=a.seeds)
        if block is not None and block >= 0:
            train["remat_block"] = block
        cfg = parse_tune_config(
            dict(
                dtype="float64",
                variables={f: "all" for f in FIELDS},
                train=train,
                heldout=dict(seeds=0),
            )
        )
        pb = make_problem(cfg)
        if block == -1:
            pb = pb._replace(sim=pb.sim._replace(remat=False, remat_block=0))
        th = jnp.asarray(pb.space.to_log(pb.params.gains)[None])
        seeds = jnp.arange(1000, 1000 + a.seeds)
        f = jax.jit(lambda t, pb=pb, s=seeds: objective(pb, pb.params, pb.scenario, t, s)[0])
        t0 = time.perf_counter()
        grads[name] = np.asarray(jax.grad(f)(th))[0]
        t_grad[name] = time.perf_counter() - t0
    n = len(grads["plain"])
    res = {"n": n, "grad_seconds": t_grad}
    g = grads["nested"]
    for other in ("step", "plain"):
        d = np.abs(grads[other] - g).max() / np.abs(g).max()
        res[f"nested_vs_{other}_max_rel"] = float(d)
    th0 = np.asarray(th)
    fd = {}
    t0 = time.perf_counter()
    for h in a.steps:
        rows = []
        for j in range(n):
            for sgn in (1, -1):
                x = th0.copy()
                x[0, j] += sgn * h
                rows.append(x)
        vals = np.array([float(f(jnp.asarray(r))) for r in rows])
        fd[h] = (vals[0::2] - vals[1::2]) / (2 * h)
    res["fd_seconds"] = time.perf_counter() - t0
    scale = np.abs(g).max()
    for h, d in fd.items():
        rel = np.abs(d - g) / np.maximum(np.abs(g), 1e-300)
        big = np.abs(g) > 1e-3 * scale
        res[f"h={h:g}"] = dict(
            max_abs_err_over_max_g=float(np.abs(d - g).max() / scale),
            median_rel=float(np.median(rel)),
            max_rel_where_g_above_1em3_max=float(rel[big].max()),
            n_within_1em3_rel=int((rel <= 1e-3).sum()),
        )
    print(json.dumps(res, indent=1))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(res, fh, indent=1)


if __name__ == "__main__":
    main()
