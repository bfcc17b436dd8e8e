"""``jaxquad report [--config FILE.toml] [--gains FILE | --gains [LABEL=]FILE|table2 ...]
[--controller ptcm|cmtc|both] [--seeds N] [--duration T] [--dtype float32|float64]
[--chunk N] --out DIR [--resume|--force]``: parse, validate, run the Monte Carlo, write the
report.

``--gains`` once with a bare path merges that tuner ``gains.toml`` into the base (every
controller). Repeated (or once as ``LABEL=FILE`` or ``table2``), it names the gain sets of
one controller compared side by side on the same seeds, the first the baseline:
``--controller ptcm --gains table2 --gains tuned=out/tune/gains.toml``.

Bad input (flags, config, ``--gains`` file, a non-empty DIR without ``--resume`` /
``--force``) exits 2 before anything is written. On CPU the command runs one XLA host
device per core (``--xla_force_host_platform_device_count``, unless ``XLA_FLAGS`` sets it),
chunks going round-robin to the devices.
"""

from __future__ import annotations

import sys
from pathlib import Path

from jaxquad.cli import env

__all__ = ["add_parser", "run"]


def add_parser(subparsers):
    r = subparsers.add_parser("report", help="Monte Carlo robustness report (HTML + JSON + PNG)")
    r.add_argument("--config", help="report TOML or simulate TOML (docs/reports.md)")
    r.add_argument(
        "--gains",
        action="append",
        metavar="[LABEL=]FILE|table2",
        help="a tuner gains.toml merged into the base; repeated (or LABEL=FILE, table2: the "
        "base gains), the gain sets of one controller compared side by side",
    )
    from jaxquad.control import registry

    choices = [*registry.CONTROLLERS, "both"]
    r.add_argument("--controller", choices=choices, help="default both")
    r.add_argument("--seeds", type=int, help="number of seeds, from 0 (default 4096)")
    r.add_argument("--duration", type=float, help="seconds (default 80)")
    r.add_argument("--dtype", choices=["float32", "float64"], help="default float32")
    r.add_argument("--chunk", type=int, help="seeds per chunk file (default 512)")
    r.add_argument("--out", required=True, help="output directory (new or empty)")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true", help="run only the chunks not yet in DIR")
    g.add_argument("--force", action="store_true", help="discard a previous report in DIR")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=run)
    return r


def _flags(args) -> dict:
    from jaxquad.config import ConfigError

    for flag, v, ok, rng in (
        ("--seeds", args.seeds, lambda x: 0 < x < 2**31, "1 <= N < 2**31"),
        ("--duration", args.duration, lambda x: 0 < x < float("inf"), "T > 0 (s)"),
        ("--chunk", args.chunk, lambda x: x > 0, "N >= 1"),
    ):
        if v is not None and not ok(v):
            raise ConfigError(f"{flag} {v}: out of range, need {rng}")
    from jaxquad.control import registry

    both = list(registry.CONTROLLERS)
    ctrl = {"both": both, None: None}.get(args.controller, [args.controller])
    return {
        "controllers": ctrl,
        "seeds": args.seeds,
        "sim.duration": args.duration,
        "sim.dtype": args.dtype,
        "chunk": args.chunk,
    }


def run(args) -> int:
    from jaxquad.jobs.outdir import check_job
    from jaxquad.jobs.record import fingerprint
    from jaxquad.report.config import load_report_config, resolved_text

    cfg, base_cfg = load_report_config(args.config, _flags(args), args.gains)
    text = resolved_text(cfg, base_cfg)
    out = Path(args.out)
    check_job(out, text, args.resume, args.force, what="report")
    env.host_devices()
    env.enable_x64(cfg.sim.dtype)
    import jax

    from jaxquad.report import study

    study.prepare(out, text, args.force)
    n = cfg.seeds.count
    what = "+".join(cfg.controllers)
    if cfg.sets:
        what += f" gain sets {' vs '.join(x.label for x in cfg.sets)}"
    print(
        f"report {what}: {n} seeds x {cfg.sim.duration:g} s at dt = "
        f"{cfg.sim.dt:g} s ({cfg.sim.dtype}), chunks of {min(cfg.chunk, n)} seeds on "
        f"{len(jax.devices())} {jax.devices()[0].platform} device(s)",
        flush=True,
    )
    try:
        written, t = study.run(cfg, base_cfg, out, text, fingerprint(text), not args.quiet)
    except KeyboardInterrupt:
        print(f"interrupted: finished chunks are in {out / 'chunks'}; rerun with --resume",
              file=sys.stderr)  # fmt: skip
        return 130
    rate = t["env_steps_per_s"]
    print(
        f"{t['chunks_run']} chunks run ({t['chunks_skipped']} already done): compile "
        f"{t['compile_s']:.1f} s, run {t['run_s']:.1f} s"
        + (f" ({rate:.3g} env-steps/s)" if rate else "")
        + f", report {t['report_s']:.1f} s (worst seeds re-run in {t['worst_resim_s']:.1f} s of it)"
    )
    print(f"wrote {', '.join(written)} to {out}")
    return 0
