"""``jaxquad tune [CONFIG.toml] --out DIR [--controller C] [--method M] [--budget B]
[--resume]``: parse, validate, tune, evaluate, write.

With no config the default problem is tuned (docs/tuning.md): the controller's slopes and
learning rates on all axes, separable CMA-ES, 40 generations. Outputs (atomic): ``gains.toml`` (a
``[ptcm]``/``[cmtc]`` fragment for ``jaxquad simulate --config``), ``history.csv``,
``validation.csv``, ``timings.csv``, ``progress.png``, ``heldout.json``,
``heldout_seeds.csv``, ``heldout.png`` (with test missions ``heldout_missions.csv`` and
``heldout_<mission>.png``), ``checkpoint.pkl``. An existing non-empty DIR is an
error without ``--resume``; bad configuration exits 2 before anything is written.
"""

from __future__ import annotations

import sys
from pathlib import Path

from jaxquad.cli import env

__all__ = ["add_parser", "run"]


def add_parser(subparsers):
    t = subparsers.add_parser("tune", help="tune gains under chattering and divergence constraints")
    t.add_argument(
        "config", nargs="?", help="tuning TOML (docs/tuning.md); default: the default problem"
    )
    t.add_argument("--out", required=True, help="output directory (new or empty)")
    from jaxquad.control import registry

    t.add_argument("--controller", choices=registry.CONTROLLERS, help="overrides the config's")
    t.add_argument("--method", choices=["cmaes", "gradient", "random", "hybrid"])
    t.add_argument("--budget", help="generations (default 80g) or wall clock (10m, 1h)")
    t.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint.pkl")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=run)
    return t


def _check_out(out: Path, text: str, resume: bool) -> None:
    from jaxquad.config import ConfigError
    from jaxquad.jobs.outdir import check_job
    from jaxquad.tune.study import CHECKPOINT

    check_job(out, text, resume, force=False, what="tuning", force_hint=False)
    if resume and out.exists() and any(out.iterdir()) and not (out / CHECKPOINT).exists():
        raise ConfigError(f"--resume: no {CHECKPOINT} in '{out}'")


def run(args) -> int:
    import time

    started = time.perf_counter()  # the wall-clock budget counts from here

    from jaxquad.tune.config import load_tune_config, resolved_text

    over = {"controller": args.controller, "method": args.method, "budget": args.budget}
    cfg = load_tune_config(args.config, over)
    out = Path(args.out)
    text = resolved_text(cfg)
    _check_out(out, text, args.resume)
    env.enable_x64(cfg.dtype)

    from tqdm import tqdm

    from jaxquad.tune.api import tune
    from jaxquad.tune.config import parse_budget

    kind, amount = parse_budget(cfg.budget)
    bar = None

    def progress(gen, total, info):
        nonlocal bar
        if args.quiet:
            return
        if bar is None:
            fmt = "{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}<{remaining}{postfix}]"
            if kind == "seconds":
                fmt = "{desc}: generation {n_fmt} [{elapsed}{postfix}]"
            bar = tqdm(total=total, initial=gen - 1, desc="tune", file=sys.stderr,
                       dynamic_ncols=True, bar_format=fmt)  # fmt: skip
        post = {"feasible": info["feasible"], "best_val_rms": "-"}
        if info["val"] == info["val"]:  # not NaN: a feasible set was validated
            post["best_val_rms"] = f"{1e3 * info['val']:.3f}mm@g{info['through']}"
        if info["left"] is not None:
            post["left"] = f"{max(0, info['left']):.0f}s"
        bar.set_postfix(post, refresh=False)
        bar.update(1)

    print(
        f"tuning {cfg.controller} ({cfg.method}, budget {cfg.budget}): "
        f"{len(cfg.variables)} fields, {cfg.train.seeds} draws x {cfg.train.duration:g} s per "
        f"generation, validation every {cfg.validation.every}",
        flush=True,
    )
    from jaxquad.jobs.outdir import prepare_job

    prepare_job(out, text, force=False, chunks=False)
    res = tune(cfg, out, resume=args.resume, progress=progress, started=started)
    if bar is not None:
        bar.close()
    r = res.result
    print(f"{r.generations} generations ({r.stopped}), {len(r.validated)} validated sets")
    n_fail = sum(not v["feasible"] for v in r.validated)
    n_screen = sum("screen" in v and not v["screen"]["passed"] for v in r.validated)
    print(f"  {n_fail} failed a validation limit, {n_screen} failed the screen")
    if r.picked >= 0:
        v, lim = r.validated[r.picked], 1 + cfg.objective.tolerance
        ratios = "/".join(f"{v[f'ratio_{u}']:.3f}" for u in cfg.objective.constrained)
        print(
            f"  pick: generation {v['generation']} ({v['source']}), validation position RMS "
            f"{1e3 * v['rms']:.3f} mm, chattering {'/'.join(cfg.objective.constrained)} "
            f"{ratios} x base (limit {lim:g})"
        )
        if r.walk != 1:
            print(f"  walked back to t = {r.walk:g} of the way from the base gains: the "
                  "first that passed the screen")  # fmt: skip
    if r.picked < 0 and r.screen_cut:
        print(f"warning: the budget ran out in the screen after {n_screen} sets, none of "
              "which passed: the result is the base gains (a larger --budget screens "
              "more)")  # fmt: skip
    elif r.picked < 0 and n_screen:
        print(f"warning: none of the {n_screen} screened sets passed the screen: the result "
              "is the base gains")  # fmt: skip
    elif r.picked < 0:
        print("warning: no set was feasible on validation: the result is the base gains")
        if r.validated:
            print(f"  last validated set fails: {r.validated[-1]['fails']}")
    s = res.heldout
    if s is not None:
        ci = s["tracking_improvement_ci"]
        print(
            f"test ({s['n_seeds']} seeds, {cfg.heldout.duration:g} s): tracking_improvement "
            f"{s['tracking_improvement']:.3f} [{ci[0]:.3f}, {ci[1]:.3f}], diverged "
            f"{s['diverged']}, chattering ratio "
            + " ".join(f"{k}={v:.3f}" for k, v in s["chattering_ratio"].items())
        )
        if "startup" in s:
            su = s["startup"]
            w, rms = su["window"], su["position_rms"]
            lim = cfg.objective.startup_ratio
            how = "reported, not constrained" if lim is None else f"tuned within {lim:g}x"
            print(
                f"  start-up {w[0]:g}-{w[1]:g} s ({how}): position RMS "
                f"{1e3 * rms['tuned']:.2f} mm (Table 2 {1e3 * rms['table2']:.2f}), "
                "chattering ratio "
                + " ".join(f"{k}={v:.2f}" for k, v in su["chattering_ratio"].items())
            )
        for name, st in s["stressed"].items():
            worst = max(
                (v["max"] for v in st["chattering_ratio_per_seed"].values() if v), default=0
            )
            print(
                f"  stressed {name}: improvement {st['tracking_improvement']:.3f}, diverged "
                f"{st['diverged']}, worst per-seed chattering ratio {worst:.2f}"
            )
        for name, m in s.get("missions", {}).items():
            ci = m["tracking_improvement_ci"]
            print(
                f"  mission {name}: improvement {m['tracking_improvement']:.3f} [{ci[0]:.3f}, "
                f"{ci[1]:.3f}], diverged {m['diverged']}, chattering ratio "
                + " ".join(f"{k}={v:.3f}" for k, v in m["chattering_ratio"].items())
            )
    print(f"wrote {out}")
    return 0
