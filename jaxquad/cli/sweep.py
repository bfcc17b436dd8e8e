"""``jaxquad sweep CONFIG.toml --out DIR [--resume|--force] [--shard i/n]
[--coordinator HOST:PORT --num-processes N --process-id I]`` and
``jaxquad merge DIR... --out DIR``: parse, validate, run the chunks, write.

Bad input (config, shard spec, process flags, a non-empty DIR without ``--resume`` or
``--force``) exits 2 before anything is written. With ``--coordinator`` every process calls
``jax.distributed.initialize`` and runs its share of the chunks (round-robin by
``jax.process_index()``) into the one DIR (a shared filesystem); process 0 prepares DIR,
waits for every chunk file and writes the outputs.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from jaxquad.cli import env

__all__ = ["add_parser", "run", "run_merge", "parse_shard"]


def add_parser(subparsers):
    s = subparsers.add_parser("sweep", help="parameter sweep: chunked, resumable, sharded")
    s.add_argument("config", help="sweep TOML (docs/sweeps.md)")
    s.add_argument("--out", required=True, help="output directory (new or empty)")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true", help="run only the chunks not yet in DIR")
    g.add_argument("--force", action="store_true", help="discard a previous sweep in DIR")
    s.add_argument("--shard", default="0/1", help="i/n: run chunk c if c %% n == i")
    s.add_argument("--coordinator", help="HOST:PORT of process 0 (jax.distributed)")
    s.add_argument("--num-processes", type=int, help="processes in the jax.distributed job")
    s.add_argument("--process-id", type=int, help="this process's index, 0..N-1")
    s.add_argument("--wait", type=float, default=86400.0, help="process 0: seconds to wait")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=run)
    m = subparsers.add_parser("merge", help="combine the shards of one sweep into one DIR")
    m.add_argument("dirs", nargs="+", help="shard output directories")
    m.add_argument("--out", required=True, help="output directory (new or empty)")
    m.add_argument("--force", action="store_true", help="discard a previous sweep in DIR")
    m.set_defaults(func=run_merge)
    return s


def parse_shard(text: str) -> tuple[int, int]:
    from jaxquad.config import ConfigError

    i, sep, n = text.partition("/")
    try:
        i, n = int(i), int(n)
    except ValueError:
        raise ConfigError(f"--shard {text!r}: expected i/n with integers") from None
    if not sep or n < 1 or not 0 <= i < n:
        raise ConfigError(f"--shard {text!r}: need 0 <= i < n")
    return i, n


def _processes(args) -> tuple[int, int] | None:
    from jaxquad.config import ConfigError

    given = [args.coordinator, args.num_processes, args.process_id]
    if all(v is None for v in given):
        return None
    if any(v is None for v in given):
        raise ConfigError("--coordinator, --num-processes and --process-id go together")
    if args.num_processes < 1 or not 0 <= args.process_id < args.num_processes:
        raise ConfigError("--process-id must satisfy 0 <= I < --num-processes >= 1")
    host, _, port = args.coordinator.rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError(f"--coordinator {args.coordinator!r}: expected HOST:PORT")
    return args.process_id, args.num_processes


def _barrier(name: str) -> None:
    """All processes of the ``jax.distributed`` job meet here (JAX's public
    ``multihost_utils.sync_global_devices``: a collective over every process's devices)."""
    from jax.experimental import multihost_utils

    multihost_utils.sync_global_devices(f"jaxquad_sweep_{name}")


def run(args) -> int:
    from jaxquad.sweep.config import load_sweep_config

    cfg, base_cfg = load_sweep_config(args.config)
    shard = parse_shard(args.shard)
    procs = _processes(args)
    out = Path(args.out)

    env.host_devices()
    import jax

    if procs is not None:
        jax.distributed.initialize(args.coordinator, procs[1], procs[0])
    env.enable_x64(cfg.sim.dtype)
    from jaxquad.jobs import chunk_path, fingerprint
    from jaxquad.jobs.outdir import check_job, prepare_job
    from jaxquad.sweep import outputs
    from jaxquad.sweep import run as runner
    from jaxquad.sweep.api import OWNED, preflight

    space, plan, text = preflight(cfg, base_cfg)
    check_job(out, text, args.resume, args.force, what="sweep")
    pid, nproc = procs or (0, 1)
    if nproc > 1:
        _barrier("checked")
    if pid == 0:
        prepare_job(out, text, args.force, OWNED)
    if nproc > 1:
        _barrier("prepared")
    mine = runner.select(plan, shard, (pid, nproc))
    shard_ids = runner.select(plan, shard)
    print(
        f"sweep {'+'.join(cfg.controllers)}: {plan.n_points} points x {plan.n_seeds} seeds x "
        f"{cfg.sim.duration:g} s, {plan.n_chunks} chunks of {plan.chunk} points"
        + (f", shard {shard[0]}/{shard[1]}" if shard[1] > 1 else "")
        + (f", process {pid}/{nproc}" if nproc > 1 else ""),
        flush=True,
    )
    fp = fingerprint(text)
    try:
        stats = runner.run_chunks(cfg, base_cfg, space, out, mine, fp, not args.quiet)
    except KeyboardInterrupt:
        done = sum(chunk_path(out, c).exists() for c in shard_ids)
        print(
            f"interrupted: {done}/{len(shard_ids)} chunks in {out}; rerun with --resume",
            file=sys.stderr,
        )
        return 130
    if pid != 0:
        print(f"process {pid}: {stats['chunks_run']} chunks written to {out / 'chunks'}")
        return 0
    deadline = time.monotonic() + args.wait
    while missing := [c for c in shard_ids if not chunk_path(out, c).exists()]:
        if time.monotonic() > deadline:
            print(f"jaxquad: error: {len(missing)} chunks missing after --wait", file=sys.stderr)
            return 1
        time.sleep(0.2)
    rate = stats["env_steps_per_s"]
    extra = dict(shard=f"{shard[0]}/{shard[1]}", processes=nproc, fingerprint=fp, **stats)
    written = outputs.finish(out, cfg, space, plan, shard_ids, extra)
    print(
        f"{stats['chunks_run']} chunks run ({stats['chunks_skipped']} already done): compile "
        f"{stats['compile_s']:.1f} s, run {stats['run_s']:.2f} s"
        + (f", {rate:.3g} env-steps/s" if rate else "")
    )
    print(f"wrote {', '.join(written)} to {out}")
    return 0


def run_merge(args) -> int:
    from jaxquad.sweep.merge import merge

    out = Path(args.out)
    written = merge([Path(d) for d in args.dirs], out, force=args.force)
    print(f"wrote {', '.join(written)} to {out}")
    return 0
