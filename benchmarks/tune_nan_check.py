"""Issue #10: a 100-iteration tuning run has no NaN gradient, also with diverging seeds.

Runs the tuner's compiled step (value_and_grad + optax update, ``jaxquad.tune.loop.build``)
for ``--iterations`` on K starts drawn wide (``--perturb``, so some starts diverge), with a
large learning rate, and counts per start: iterations with a non-finite loss or gradient,
iterations with diverged training seeds, updates skipped by ``apply_if_finite``.

    python benchmarks/tune_nan_check.py sweeps/tune_smoke.toml --iterations 100 --starts 4
"""

from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp
import numpy as np

from jaxquad.config.schema import read_toml
from jaxquad.tune import make_optimizer, make_problem, parse_tune_config
from jaxquad.tune.loop import build, initial_thetas, train_seeds


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("config")
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--starts", type=int, default=4)
    ap.add_argument("--perturb", type=float, nargs=2, default=[0.25, 30.0])
    ap.add_argument("--learning-rate", type=float, default=0.3)
    a = ap.parse_args(argv)
    raw = read_toml(a.config)
    raw["starts"] = dict(count=a.starts, table2=True, perturb=a.perturb)
    raw["optimizer"] = {**raw.get("optimizer", {}), "iterations": a.iterations}
    raw["optimizer"]["learning_rate"] = a.learning_rate
    cfg = parse_tune_config(raw)
    pb = make_problem(cfg)
    opt = make_optimizer(cfg.optimizer)
    theta0, mult, _ = initial_thetas(cfg, pb)
    theta = jnp.asarray(theta0, pb.dtype)
    state = jax.vmap(opt.init)(theta)
    step, _ = build(pb, opt)
    K = a.starts
    bad_loss, bad_grad, div_it = np.zeros(K, int), np.zeros(K, int), np.zeros(K, int)
    for it in range(a.iterations):
        theta, state, terms, gnorm = step(
            theta,
            state,
            jnp.asarray(mult, pb.dtype),
            jnp.asarray(train_seeds(cfg, it)),
            pb.params,
            pb.scenario,
        )
        bad_loss += ~np.isfinite(np.asarray(terms["total"]))
        bad_grad += ~np.isfinite(np.asarray(gnorm))
        div_it += np.asarray(terms["diverged"]) > 0
    res = dict(
        iterations=a.iterations,
        starts=K,
        lanes_per_iteration=K * cfg.train.seeds,
        nonfinite_loss=bad_loss.tolist(),
        nonfinite_grad=bad_grad.tolist(),
        iterations_with_diverged_seeds=div_it.tolist(),
        skipped_updates=np.asarray(state.total_notfinite).tolist(),
        theta_finite=bool(np.all(np.isfinite(np.asarray(theta)))),
    )
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
