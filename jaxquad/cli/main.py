"""``jaxquad`` command line: parse, validate, call a library function, write.

Errors in the input (bad flags, bad configuration, unwritable output) print one line
``jaxquad: error: ...`` and exit with status 2, before anything is written.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

__all__ = ["main"]


class UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, no usage dump
        raise UsageError(message)


def _check_out_dir(path: str) -> Path:
    from jaxquad.cli.paths import check_out_dir  # imports JAX: after the XLA flags are set

    return check_out_dir(path)


def _simulate(args) -> int:
    from jaxquad.config import enable_x64_if_needed, load_config
    from jaxquad.report.paper import CONTROLLERS, metrics_json, simulate, window_name, write_outputs

    cfg = load_config(
        args.config, {"sim.duration": args.duration, "sim.dt": args.dt, "sim.dtype": args.dtype}
    )
    out = _check_out_dir(args.out)
    enable_x64_if_needed(cfg)  # the precision step (float64 by default), before any array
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
    except ValueError:
        raise UsageError(f"expected comma-separated integers, got {text!r}") from None
    if not vals or any(v <= 0 for v in vals):
        raise UsageError(f"expected positive integers, got {text!r}")
    return vals


def _bench(args) -> int:
    from jaxquad.batch import bench
    from jaxquad.files import write_json

    for d in args.dtypes:
        if d not in ("float32", "float64"):
            raise UsageError(f"--dtypes: {d!r} is not float32 or float64")
    if args.json:
        _check_out_dir(str(Path(args.json).parent) or ".")
    opts = dict(
        controllers=args.controllers,
        batches=args.batches,
        chunks=args.chunks,
        lanes=args.lanes,
        dtypes=args.dtypes,
        steps=args.steps,
        repeats=args.repeats,
        devices=args.devices,
    )
    print(bench.header(), flush=True)
    rows = bench.main_devices(argparse.Namespace(**opts))
    print(bench._table(rows))
    if args.json:
        write_json(args.json, {"header": bench.header(), "rows": rows})
        print(f"wrote {args.json}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="jaxquad", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    s = sub.add_parser("simulate", help="run the paper scenario and write figures + metrics")
    s.add_argument("--controller", choices=["ptcm", "cmtc", "both"], default="both")
    s.add_argument("--duration", type=float, help="seconds (default 80)")
    s.add_argument("--dt", type=float, help="controller/plant step in seconds (default 0.001)")
    s.add_argument("--dtype", choices=["float32", "float64"], help="default float64")
    s.add_argument("--config", help="TOML file (see README, Configuration)")
    s.add_argument("--out", required=True, help="output directory")
    s.set_defaults(func=_simulate)
    b = sub.add_parser("bench", help="closed-loop throughput, compile time, peak RSS")
    b.add_argument("--controllers", type=lambda t: t.split(","), default=["ptcm", "cmtc"])
    b.add_argument("--batches", type=_ints, default=[1, 64, 1024, 4096])
    b.add_argument("--chunks", type=_ints, default=None, help="chunk sizes (engine default)")
    b.add_argument("--lanes", type=_ints, default=None, help="runs per block (engine default)")
    b.add_argument("--dtypes", type=lambda t: t.split(","), default=["float32"])
    b.add_argument("--devices", type=_ints, default=[1, 2], help="device counts, e.g. 1,2")
    b.add_argument("--steps", type=int, default=200, help="closed-loop steps per run")
    b.add_argument("--repeats", type=int, default=3)
    b.add_argument("--json", help="write the rows as JSON to this file")
    b.set_defaults(func=_bench)
    from jaxquad.tune.cli import add_parser as _tune_parser

    _tune_parser(sub)
    from jaxquad.sweep.cli import add_parser as _sweep_parser

    _sweep_parser(sub)
    from jaxquad.report.cli import add_parser as _report_parser

    _report_parser(sub)
    return p


#: XLA options the CLI turns on unless ``XLA_FLAGS`` already sets them: 512-bit vectors
#: (AVX-512 machines; a hint elsewhere), ~13 % faster closed loops; LLVM at -O2 instead of
#: -O3, ~20 % less compile time for the same speed and the same numbers (README,
#: "Performance")
CPU_FLAGS = {"xla_cpu_prefer_vector_width": "512", "xla_backend_optimization_level": "2"}


def _default_xla_flags() -> None:
    """Add :data:`CPU_FLAGS` to ``XLA_FLAGS`` (read when JAX creates its CPU backend)."""
    flags = os.environ.get("XLA_FLAGS", "")
    extra = [f"--{k}={v}" for k, v in CPU_FLAGS.items() if k not in flags]
    if extra:
        os.environ["XLA_FLAGS"] = " ".join([flags, *extra]).strip()


#: where the CLI keeps compiled programs between runs, unless ``JAX_COMPILATION_CACHE_DIR``
#: is set: ``$JAXQUAD_CACHE_DIR`` (``off`` disables it), else ``$XDG_CACHE_HOME/jaxquad/xla``
#: or ``~/.cache/jaxquad/xla``; at most :data:`CACHE_MAX_BYTES` (least recently used go)
CACHE_MAX_BYTES = 2 * 1024**3


def compile_cache_dir() -> Path | None:
    """The persistent compilation cache the CLI uses, or None (off)."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    own = os.environ.get("JAXQUAD_CACHE_DIR", "")
    if own.lower() == "off":
        return None
    if own:
        return Path(own)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "jaxquad" / "xla"


def repair_cache(path: Path) -> None:
    """Give every entry of the cache at ``path`` that lacks one an access-time file.

    JAX's size-limited cache reads an ``<key>-atime`` file beside each ``<key>-cache`` entry
    whenever it writes, and fails on an entry without one (written by a process that used
    the same directory with no size limit): every later write is then lost, with a warning,
    and every run compiles again. Such entries get the oldest time, so they go first."""
    try:
        for entry in path.glob("*-cache"):
            atime = entry.with_name(entry.name.removesuffix("-cache") + "-atime")
            if not atime.exists():
                atime.write_bytes((0).to_bytes(8, "little"))
    except OSError:
        pass  # unreadable or read-only: JAX reports what it cannot do


def _compile_cache() -> None:
    """Turn on JAX's persistent compilation cache (a second ``jaxquad report`` or ``sweep``
    of the same configuration loads its programs instead of compiling them: README,
    "Command line"). Set in the environment, so worker processes inherit it, and in
    ``jax.config`` if JAX is already imported. ``bench`` measures compilation and
    leaves it off."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return  # the user's own cache: JAX read it at import
    path = compile_cache_dir()
    if path is None:
        return
    repair_cache(path)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(path)
    os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(CACHE_MAX_BYTES))
    if "jax" in sys.modules:  # it read its configuration at import: tell it now
        import jax
        from jax.experimental.compilation_cache import compilation_cache as cc

        jax.config.update(
            "jax_compilation_cache_max_size", int(os.environ["JAX_COMPILATION_CACHE_MAX_SIZE"])
        )
        cc.set_cache_dir(str(path))
        cc.reset_cache()  # forget a "no cache" decided by anything compiled at import


def main(argv=None) -> int:
    _default_xla_flags()
    from jaxquad.config import ConfigError

    try:
        args = build_parser().parse_args(argv)
        if args.command != "bench":
            _compile_cache()
        return args.func(args)
    except (UsageError, ConfigError) as err:
        print(f"jaxquad: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
