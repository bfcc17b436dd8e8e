"""``jaxquad tune CONFIG.toml --out DIR [--resume]``: parse, validate, tune, evaluate, write.

Outputs (atomic): ``gains.toml`` (a ``[ptcm]``/``[cmtc]`` fragment for ``jaxquad simulate
--config``), ``history.csv``, ``timings.csv``, ``loss.png``, ``heldout.json``,
``heldout.png``, ``checkpoint.npz``. An existing non-empty DIR is an error without
``--resume``; bad configuration exits 2 before anything is written.
"""

from __future__ import annotations

import sys
from pathlib import Path

from jaxquad.cli.paths import check_out_dir

__all__ = ["add_parser", "run"]


def add_parser(subparsers):
    t = subparsers.add_parser("tune", help="tune gains by gradient descent through the closed loop")
    t.add_argument("config", help="tuning TOML (docs/tuning.md)")
    t.add_argument("--out", required=True, help="output directory (new or empty)")
    t.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint.npz")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=run)
    return t


def _check_out(out: Path, resume: bool):
    import jaxquad as jq
    from jaxquad.tune.loop import CHECKPOINT

    if out.exists() and not out.is_dir():
        raise jq.ConfigError(f"--out '{out}': not a directory")
    busy = out.exists() and any(out.iterdir())
    if busy and not resume:
        raise jq.ConfigError(f"--out '{out}': directory is not empty (use --resume to continue)")
    if resume and busy and not (out / CHECKPOINT).exists():
        raise jq.ConfigError(f"--resume: no {CHECKPOINT} in '{out}'")
    check_out_dir(out)


def run(args) -> int:
    from jaxquad.tune.config import load_tune_config

    cfg = load_tune_config(args.config)
    out = Path(args.out)
    _check_out(out, args.resume)

    import numpy as np
    from tqdm import tqdm

    from jaxquad.tune.api import tune

    bar = None

    def progress(it, n, loss, val):
        nonlocal bar
        if args.quiet:
            return
        if bar is None:
            bar = tqdm(total=n, initial=it, desc="tune", file=sys.stderr, dynamic_ncols=True)
        bar.set_postfix(loss=f"{loss:.4g}", val=f"{val:.4g}")
        bar.update(1)

    print(
        f"tuning {cfg.controller} ({cfg.method}): {cfg.starts.count} starts x "
        f"{cfg.train.seeds} seeds x {cfg.train.duration:g} s",
        flush=True,
    )
    res = tune(cfg, out, resume=args.resume, progress=progress)
    if bar is not None:
        bar.close()
    if not np.isfinite(res.result.val_loss).any():
        v = cfg.validation
        limits = (v.max_chattering, v.max_chattering_seed, v.max_diverged)
        limited = any(x is not None for x in limits)
        why = "met validation's limits" if limited else "stayed finite"
        print(f"warning: no set {why} on the validation seeds: the result is the base gains")
    st = res.result.stress
    if st is not None:
        s = cfg.validation.stress
        where = f"{s.seeds} seeds of the family x {s.scale:g}"
        if st["passed"] >= 0:
            print(f"stress screen ({where}): candidate {st['passed'] + 1} passed")
        elif np.isfinite(res.result.val_loss).any():
            print(f"warning: no candidate passed the stress screen ({where}): the base gains")
    summary = res.heldout
    if summary is not None:
        ci = summary["tracking_improvement_ci"]
        print(
            f"held-out ({summary['n_seeds']} seeds, {cfg.heldout.duration:g} s): "
            f"tracking_improvement {summary['tracking_improvement']:.3f} "
            f"[{ci[0]:.3f}, {ci[1]:.3f}], diverged {summary['diverged']}, chattering ratio "
            + " ".join(f"{k}={v:.2f}" for k, v in summary["chattering_ratio"].items())
        )
    print(f"wrote {out}")
    return 0
