"""Writing output files so that a kill never leaves half a file: every writer goes through
:func:`atomic_write` (a temporary file in the same folder, fsync, then ``os.replace``), so a
reader, or a ``--resume``, sees the old file or the new one. JSON is strict (a non-finite
float becomes ``null``: :func:`json_safe`)."""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

import numpy as np

__all__ = ["atomic_write", "atomic_savez", "json_safe", "write_json"]


def atomic_write(path: Path | str, data: str | bytes) -> None:
    """Write ``data`` to ``path`` atomically. The temporary name carries the process id, so
    processes writing into one folder (``jax.distributed``, array jobs) never share one."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data.encode() if isinstance(data, str) else data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def png_bytes(fig, dpi: int = 110) -> bytes:
    """A matplotlib figure as PNG bytes (what the tuner, sweeps and reports write)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def atomic_savefig(path: Path | str, fig, dpi: int = 110) -> None:
    """``fig`` as a PNG at ``path``, atomically."""
    atomic_write(path, png_bytes(fig, dpi))


def atomic_savez(path: Path | str, **arrays) -> None:
    """``np.savez`` of ``arrays`` to ``path``, atomically."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write(path, buf.getvalue())


def json_safe(x):
    """``x`` with every non-finite float (e.g. the improvement of a term that is 0 for both
    gain sets) replaced by ``None``, through dicts, lists and tuples."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    if isinstance(x, float | np.floating) and not np.isfinite(x):
        return None
    return x


def write_json(path: Path | str, obj, indent: int = 2) -> None:
    """Strict JSON (:func:`json_safe`; other objects by ``str``), atomically."""
    text = json.dumps(json_safe(obj), indent=indent, allow_nan=False, default=str)
    atomic_write(path, text + "\n")
