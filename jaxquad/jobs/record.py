"""What a job directory records about itself: the resolved configuration as TOML
(:func:`to_toml`), its fingerprint (stamped into chunk files and manifests, checked on
``--resume``) and the environment that ran it (:func:`environment`)."""

from __future__ import annotations

import hashlib
import json
import math
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np

__all__ = ["to_toml", "drop_none", "fingerprint", "environment"]


def drop_none(x):
    """``x`` without the ``None`` entries of its dicts (TOML has no null), through lists."""
    if isinstance(x, dict):
        return {k: drop_none(v) for k, v in x.items() if v is not None}
    if isinstance(x, list):
        return [drop_none(v) for v in x]
    return x


def _val(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf") if v == v else "nan"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_val(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_val(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def to_toml(d: dict, prefix: str = "") -> str:
    """A small TOML writer for resolved configurations (tables, arrays of tables, scalars,
    lists; an empty ``parameters`` list is left out)."""
    simple, tables, arrays = [], [], []
    for k, v in d.items():
        if isinstance(v, dict):
            tables.append((k, v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            arrays.append((k, v))
        elif not (isinstance(v, list) and not v and k == "parameters"):
            simple.append(f"{k} = {_val(v)}")
    out = "\n".join(simple) + ("\n" if simple else "")
    for k, v in tables:
        name = f"{prefix}{k}"
        inner = to_toml(v, name + ".")
        out += f"\n[{name}]\n{inner}" if any(not isinstance(x, dict) for x in v.values()) else inner
    for k, v in arrays:
        for item in v:
            out += f"\n[[{prefix}{k}]]\n" + "".join(f"{kk} = {_val(x)}\n" for kk, x in item.items())
    return out


def fingerprint(text: str) -> str:
    """16 hex digits of the SHA-256 of a resolved configuration's text."""
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _git_revision() -> str | None:
    root = Path(__file__).resolve().parents[2]
    try:
        r = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        )
        return r.stdout.strip() or None if r.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def environment() -> dict:
    """The command line, jaxquad / jax / numpy / python versions, platform, device, device
    count, process count and git revision (what a manifest or report records)."""
    import jax

    from jaxquad._version import __version__

    dev = jax.devices()[0]
    return dict(
        command=" ".join(["jaxquad", *sys.argv[1:]]) if sys.argv else "",
        jaxquad=__version__,
        jax=jax.__version__,
        numpy=np.__version__,
        python=platform.python_version(),
        platform=dev.platform,
        device=getattr(dev, "device_kind", str(dev)),
        n_local_devices=jax.local_device_count(),
        process_count=jax.process_count(),
        git_revision=_git_revision(),
    )
