"""The chunk store and the one chunk runner of every long command.

A chunk is a job's unit of work and of ``--resume``: ``DIR/chunks/chunk_<c>.npz``, written
atomically (:func:`~jaxquad.jobs.files.atomic_savez`) with the job's fingerprint, so it is
on disk whole or not at all. :func:`missing` says which chunks a run still has to do;
:func:`run_chunks` runs them: one worker thread per device slot (:func:`workers`), each
taking every n-th chunk of the to-do list, calling the command's ``call(c, device)`` and
writing what it returns. On CPU every slot is the first host device: XLA:CPU runs calls
from several threads side by side, one core each, on one compiled program; elsewhere each
device has its own (``jaxquad.batch.compile_per_device``). A chunk's numbers depend only
on its inputs, never on the worker or the order, so a resumed or re-split job gives the
same files, bit for bit.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from jaxquad.jobs.files import atomic_savez

__all__ = [
    "chunk_path", "read_chunk", "write_chunk", "missing", "workers", "map_chunks", "run_chunks",
]  # fmt: skip


def chunk_path(out: Path, c: int) -> Path:
    return Path(out) / "chunks" / f"chunk_{c:05d}.npz"


def read_chunk(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def write_chunk(out: Path, c: int, data: dict, fingerprint: str) -> None:
    """``data`` (name -> array) and the job's ``fingerprint`` as chunk ``c``, atomically."""
    atomic_savez(chunk_path(out, c), **data, fingerprint=np.asarray(fingerprint))


def missing(out: Path, ids) -> list[int]:
    """The chunks of ``ids`` with no file in ``DIR/chunks`` yet, in order."""
    return [c for c in ids if not chunk_path(out, c).exists()]


def workers(devs: list) -> list:
    """The device of each worker thread: on CPU every worker runs one program on the first
    host device (XLA:CPU runs calls from several threads at once, so N workers keep N
    cores busy with one compile instead of N); elsewhere one worker per device."""
    return [devs[0]] * len(devs) if devs[0].platform == "cpu" else list(devs)


def map_chunks(todo: list[int], fn, slots: list) -> None:
    """``fn(c, device)`` for every chunk ``c`` of ``todo``: one worker thread per entry of
    ``slots`` (:func:`workers`), worker ``w`` taking chunks ``w, w + n, w + 2n, ...``. The
    first error (or Ctrl-C) stops the workers after the chunks in flight, and is raised.
    What :func:`run_chunks` runs its chunks on, and the tuner its in-memory evaluations."""
    stop = threading.Event()
    n = max(1, min(len(slots), len(todo)))

    def worker(w: int) -> None:
        try:
            for c in todo[w::n]:
                if stop.is_set():
                    return
                fn(c, slots[w])
        except BaseException:
            stop.set()
            raise

    if n == 1:
        worker(0)
        return
    pool = ThreadPoolExecutor(n)
    try:
        for f in [pool.submit(worker, w) for w in range(n)]:
            f.result()
    except BaseException:
        stop.set()
        raise
    finally:
        pool.shutdown(wait=False)


def run_chunks(
    out: Path,
    todo: list[int],
    call,
    *,
    fingerprint: str,
    slots: list,
    runs,
    steps_per_run: int,
    desc: str,
    pause_env: str | None = None,
    progress: bool = True,
    compile_s: float = 0.0,
    skipped: int = 0,
) -> dict:
    """Run chunks ``todo``: ``call(c, device) -> {name: numpy array}`` on the worker of
    ``device`` (``slots``: one entry per worker, :func:`workers`), each result written as
    chunk ``c`` with ``fingerprint``. ``runs(c)``: the runs (lanes kept) of chunk ``c``,
    for the progress bar and the env-step count. The environment variable ``pause_env``
    (seconds) sleeps after every chunk write: a test hook that lets a test kill a job
    between chunks. Returns the job's run record: ``compile_s`` (as given: the caller
    compiles before the clock starts), ``run_s``, ``env_steps``, ``chunks_run``,
    ``chunks_skipped`` (``skipped``: the chunks already on disk) and ``env_steps_per_s``.
    The first error (or Ctrl-C) stops the workers after the chunks in flight."""
    Path(out, "chunks").mkdir(parents=True, exist_ok=True)
    stats = dict(compile_s=compile_s, run_s=0.0, env_steps=0, chunks_run=0)
    stats["chunks_skipped"] = skipped
    total = sum(runs(c) for c in todo)
    bar = tqdm(total=total, unit="run", desc=desc, file=sys.stderr, disable=not progress,
               dynamic_ncols=True)  # fmt: skip
    lock, start = threading.Lock(), time.perf_counter()
    pause = float(os.environ.get(pause_env, "0") or 0) if pause_env else 0.0

    def one(c: int, d) -> None:
        write_chunk(out, c, call(c, d), fingerprint)
        with lock:
            stats["env_steps"] += runs(c) * steps_per_run
            stats["chunks_run"] += 1
            stats["run_s"] = time.perf_counter() - start
            bar.update(runs(c))
            bar.set_postfix_str(f"{stats['env_steps'] / stats['run_s']:.3g} env-steps/s", False)
        if pause:
            time.sleep(pause)

    try:
        map_chunks(todo, one, slots)
    finally:
        bar.close()
    stats["env_steps_per_s"] = stats["env_steps"] / stats["run_s"] if stats["run_s"] else None
    return stats
