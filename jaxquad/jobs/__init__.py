"""The job directory every long command shares (``jaxquad sweep``, ``report``, ``tune``).

A job directory ``DIR`` holds:

* ``config.toml``: the resolved configuration (every default filled in), written first.
  Its :func:`~jaxquad.jobs.record.fingerprint` is stamped into every chunk file and the
  manifest; ``--resume`` continues only a directory whose ``config.toml`` is this very job
  (:func:`~jaxquad.jobs.outdir.check_job`), ``--force`` removes the files the command
  owns and nothing else (:func:`~jaxquad.jobs.outdir.prepare_job`);
* ``chunks/chunk_<c>.npz``: the unit of work and of ``--resume``, each written atomically
  (:mod:`jaxquad.jobs.files`): a chunk is on disk whole or not at all. The one chunk runner
  (:func:`~jaxquad.jobs.chunks.run_chunks`) runs the missing chunks, one worker thread per
  device, and reports how many it ran and how many it skipped;
* the outputs and a manifest with the environment record
  (:func:`~jaxquad.jobs.record.environment`).

This package sits below ``tune/``, ``sweep/`` and ``report/`` (which never import each
other) and above the simulator; nothing in it knows a controller or a metric.
"""

from jaxquad.jobs.chunks import chunk_path, missing, read_chunk, run_chunks, workers, write_chunk
from jaxquad.jobs.files import (
    atomic_savefig,
    atomic_savez,
    atomic_write,
    json_safe,
    png_bytes,
    write_json,
)
from jaxquad.jobs.outdir import check_job, check_writable, prepare_job
from jaxquad.jobs.record import environment, fingerprint, to_toml

__all__ = [
    "atomic_savefig", "atomic_savez", "atomic_write", "check_job", "check_writable",
    "chunk_path", "environment", "fingerprint", "json_safe", "missing", "png_bytes",
    "prepare_job", "read_chunk", "run_chunks", "to_toml", "workers", "write_chunk",
    "write_json",
]  # fmt: skip
