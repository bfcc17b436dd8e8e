"""``jaxquad`` command line: parse, validate, call a library function, write.

Errors in the input (bad flags, bad configuration, unwritable output) print one line
``jaxquad: error: ...`` and exit with status 2, before anything is written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from jaxquad.cli import env

__all__ = ["main", "build_parser"]

DESCRIPTION = """\
Batch simulation and gain tuning of the PTCM quadrotor controller (Nafia et al., 2018)
and its CMTC comparison, on CPU or GPU with JAX."""
EPILOG = """\
examples:
  jaxquad simulate --out out/demo                    the paper's scenario, both controllers
  jaxquad report --controller ptcm --seeds 1024 --out out/report   Monte Carlo report
  jaxquad sweep sweeps/sweep_lambda_grid.toml --out out/sweep       parameter sweep
  jaxquad tune --controller ptcm --out out/tune      tune the gains (40 generations by default)
  jaxquad bench                                      closed-loop throughput

`jaxquad COMMAND --help` lists a command's options; README.md and docs/ explain them.
Bad input exits with status 2 and one line naming the field."""


class UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, no usage dump
        raise UsageError(message)


def _check_out_dir(path: str) -> Path:
    from jaxquad.jobs.outdir import check_writable  # imports JAX: after the XLA flags

    return check_writable(path)


def _simulate(args) -> int:
    from jaxquad.config import ConfigError, load_config
    from jaxquad.config.reference import is_family
    from jaxquad.report.paper import CONTROLLERS, metrics_json, simulate, window_name, write_outputs

    cfg = load_config(
        args.config, {"sim.duration": args.duration, "sim.dt": args.dt, "sim.dtype": args.dtype}
    )
    if is_family(cfg.reference):
        raise ConfigError(
            "config field 'reference.family': jaxquad simulate runs one mission; a family "
            "draws one per seed (jaxquad sweep or report, or jaxquad.evaluate)"
        )
    out = _check_out_dir(args.out)
    env.enable_x64(cfg.sim.dtype)  # the precision step (float64 by default), before any array
    names = CONTROLLERS if args.controller == "both" else (args.controller,)
    results = {}
    for name in names:
        print(
            f"simulating {name}: {cfg.sim.duration:g} s at dt = {cfg.sim.dt:g} s ({cfg.sim.dtype})",
            flush=True,
        )
        results[name] = simulate(name, cfg)
    written = write_outputs(out, results)
    for name, (metrics, traj) in results.items():
        m = metrics_json(metrics, traj["windows"])
        w = window_name(tuple(traj["windows"][-1]))
        r = m["windows"][w]["rmse"]
        c = m["windows"][w]["chattering"]
        print(
            f"{name}: diverged={m['diverged']}  RMS[{w}] x={r['x']:.4f} y={r['y']:.4f} "
            f"z={r['z']:.4f} m  chattering u2={c['u2']:.3g} u3={c['u3']:.3g}"
        )
    print(f"wrote {len(written)} entries to {out}")
    return 0


def _ints(text: str) -> list[int]:
    try:
        vals = [int(v) for v in text.split(",") if v]
    except ValueError:  # (argparse names the flag in the message)
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None
    if not vals or any(v <= 0 for v in vals):
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return vals


def _bench(args) -> int:
    from jaxquad.batch import bench
    from jaxquad.jobs.files import write_json

    for d in args.dtypes:
        if d not in ("float32", "float64"):
            raise UsageError(f"--dtypes: {d!r} is not float32 or float64")
    if any(v < 2 for v in args.lanes or ()):  # one lane rounds differently (batch.run)
        raise UsageError(f"--lanes: expected integers >= 2, got {args.lanes}")
    for r in args.reference:
        if r not in bench.REFERENCES:
            raise UsageError(f"--reference: {r!r} is not one of {', '.join(bench.REFERENCES)}")
    if args.json:
        _check_out_dir(str(Path(args.json).parent) or ".")
    print(bench.header(), flush=True)
    rows = bench.per_device_count(
        args.devices, controllers=args.controllers, batches=args.batches, chunks=args.chunks,
        lanes=args.lanes, dtypes=args.dtypes, steps=args.steps, repeats=args.repeats,
        references=args.reference,
    )  # fmt: skip
    print(bench.table(rows))
    if args.json:
        write_json(args.json, {"header": bench.header(), "rows": rows})
        print(f"wrote {args.json}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from jaxquad._version import __version__ as ver
    from jaxquad.control import registry

    p = _Parser(prog="jaxquad", description=DESCRIPTION, epilog=EPILOG,
                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("--version", action="version", version=f"jaxquad {ver}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    s = sub.add_parser("simulate", help="run the paper scenario and write figures + metrics")
    s.add_argument("--controller", choices=[*registry.CONTROLLERS, "both"], default="both")
    s.add_argument("--duration", type=float, help="seconds (default 80)")
    s.add_argument("--dt", type=float, help="controller/plant step in seconds (default 0.001)")
    s.add_argument("--dtype", choices=["float32", "float64"], help="default float64")
    s.add_argument("--config", help="TOML file (see README, Configuration)")
    s.add_argument("--out", required=True, help="output directory")
    s.set_defaults(func=_simulate)
    b = sub.add_parser("bench", help="closed-loop throughput, compile time, peak RSS")
    b.add_argument("--controllers", type=lambda t: t.split(","), default=list(registry.CONTROLLERS))
    b.add_argument("--batches", type=_ints, default=[1, 64, 1024, 4096])
    b.add_argument("--chunks", type=_ints, default=None, help="chunk sizes (engine default)")
    b.add_argument("--lanes", type=_ints, default=None, help="runs per block (engine default)")
    b.add_argument("--dtypes", type=lambda t: t.split(","), default=["float32"])
    b.add_argument("--devices", type=_ints, default=[1, 2], help="device counts, e.g. 1,2")
    b.add_argument("--steps", type=int, default=200, help="closed-loop steps per run")
    b.add_argument(
        "--reference", type=lambda t: t.split(","), default=["helix"],
        help="reference kinds, e.g. helix,lemniscate,waypoints (jaxquad.batch.bench.REFERENCES)",
    )  # fmt: skip
    b.add_argument("--repeats", type=int, default=3)
    b.add_argument("--json", help="write the rows as JSON to this file")
    b.set_defaults(func=_bench)
    from jaxquad.cli.tune import add_parser as _tune_parser

    _tune_parser(sub)
    from jaxquad.cli.sweep import add_parser as _sweep_parser

    _sweep_parser(sub)
    from jaxquad.cli.report import add_parser as _report_parser

    _report_parser(sub)
    return p


def main(argv=None) -> int:
    env.default_xla_flags()
    from jaxquad.config import ConfigError

    try:
        args = build_parser().parse_args(argv)
        if args.command != "bench":
            env.compile_cache()
        return args.func(args)
    except (UsageError, ConfigError) as err:
        print(f"jaxquad: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
