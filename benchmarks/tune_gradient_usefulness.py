"""How useful is the gradient the tuner steps with? (issue #10, docs/tuning.md "Gradient
usefulness").

At the Table 2 log-gains theta0 of a tuning config, compare candidate search directions
with central finite-difference slopes of the same S-seed training loss at steps
h = 1e-2, 3e-2, 1e-1 (per coordinate, 2 n len(h) forward runs):

* ``pointwise``: the reverse-mode gradient at theta0 (what a plain optax loop steps with);
* ``smoothed``: the mean of reverse-mode gradients at theta0 + sigma eps_m, m < M (Gaussian
  randomised smoothing of the gains, the pathwise estimator of grad E[L(theta + sigma eps)]);
* ``es``: the antithetic forward-only estimator sum_m (L(+) - L(-)) eps_m / (2 sigma M).

Printed per (horizon, direction, h): the fraction of coordinates whose sign agrees with the
FD slope (weighted by |FD|, and unweighted), and the Pearson correlation over coordinates.

    python benchmarks/tune_gradient_usefulness.py sweeps/tune_lambda_gamma.toml \
        --duration 4 20 --seeds 8 --samples 8 --sigma 0.05
"""

from __future__ import annotations

import argparse
import json
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jaxquad.config.schema import read_toml
from jaxquad.tune import make_problem, objective, parse_tune_config


def _total(pb, seeds, theta):
    return objective(pb, pb.params, pb.scenario, theta, seeds)[0]


def _terms_total(pb, seeds, theta):
    return objective(pb, pb.params, pb.scenario, theta, seeds)[1]["total"]


def agreement(d, fd):
    s = np.sign(d) == np.sign(fd)
    w = np.abs(fd) / np.abs(fd).sum()
    r = np.corrcoef(d, fd)[0, 1]
    return dict(sign=float(s.mean()), sign_w=float((w * s).sum()), corr=float(r))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("config")
    ap.add_argument("--duration", type=float, nargs="+", default=[4.0, 20.0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--samples", type=int, default=8, help="M perturbations (smoothed, es)")
    ap.add_argument("--sigma", type=float, default=0.05)
    ap.add_argument("--steps", type=float, nargs="+", default=[1e-2, 3e-2, 1e-1])
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    raw = read_toml(a.config)
    out = {}
    for T in a.duration:
        raw_t = {**raw, "train": {**raw.get("train", {}), "duration": T, "window": [T / 2, T]}}
        raw_t["train"]["seeds"] = a.seeds
        cfg = parse_tune_config(raw_t)
        pb = make_problem(cfg)
        p, n = pb.params, pb.space.size
        theta0 = pb.space.to_log(p.gains)
        seeds = jnp.arange(cfg.train.seed_start, cfg.train.seed_start + a.seeds, dtype=jnp.int32)
        rng = np.random.default_rng(0)
        eps = rng.standard_normal((a.samples, n))
        eps[0] = 0.0  # row 0: the pointwise gradient at theta0
        grad = jax.jit(jax.grad(partial(_total, pb, seeds)))
        fwd = jax.jit(partial(_terms_total, pb, seeds))
        t0 = time.perf_counter()
        G = np.asarray(grad(jnp.asarray(theta0 + a.sigma * eps, pb.dtype)), np.float64)
        t_grad = time.perf_counter() - t0
        # forward: FD rows (2 n len(h)) and ES rows (2 M), one call
        rows = []
        for h in a.steps:
            for j in range(n):
                for sgn in (1, -1):
                    th = theta0.copy()
                    th[j] += sgn * h
                    rows.append(th)
        es_eps = rng.standard_normal((a.samples, n))
        for m in range(a.samples):
            rows += [theta0 + a.sigma * es_eps[m], theta0 - a.sigma * es_eps[m]]
        t0 = time.perf_counter()
        L = np.asarray(fwd(jnp.asarray(np.stack(rows), pb.dtype)), np.float64)
        t_fwd = time.perf_counter() - t0
        k = 2 * n * len(a.steps)
        fd = {
            h: (L[i * 2 * n : (i + 1) * 2 * n : 2] - L[i * 2 * n + 1 : (i + 1) * 2 * n : 2])
            / (2 * h)
            for i, h in enumerate(a.steps)
        }
        Les = L[k:].reshape(a.samples, 2)
        es = ((Les[:, 0] - Les[:, 1])[:, None] * es_eps).sum(0) / (2 * a.sigma * a.samples)
        dirs = dict(pointwise=G[0], smoothed=G.mean(0), es=es)
        res = {
            "seconds": dict(grad=t_grad, forward=t_fwd),
            "fd_between_steps": {
                f"{h1:g}~{h2:g}": agreement(fd[h1], fd[h2])
                for h1, h2 in zip(a.steps, a.steps[1:], strict=False)
            },
        }
        for name, d in dirs.items():
            res[name] = {f"{h:g}": agreement(d, fd[h]) for h in a.steps}
            res[name]["norm"] = float(np.linalg.norm(d))
        out[f"T={T:g}"] = res
        print(
            f"T = {T:g} s ({a.seeds} seeds, M = {a.samples}, sigma = {a.sigma:g}):"
            f" grad call {t_grad:.1f} s, forward call {t_fwd:.1f} s (incl. compile)"
        )
        for name in ("fd_between_steps", *dirs):
            for key, v in res[name].items():
                if isinstance(v, dict):
                    print(
                        f"  {name:>16s} vs fd h={key:<8s} sign {v['sign']:.2f}  "
                        f"|fd|-weighted sign {v['sign_w']:.2f}  corr {v['corr']:+.2f}"
                    )
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return out


if __name__ == "__main__":
    main()
