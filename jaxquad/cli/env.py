"""The process plumbing of the command line, in one place (never in the library): XLA
flags, one host device per core, the persistent compilation cache, the x64 switch. Each
must run before JAX reads it (flags: before JAX creates its CPU backend; x64: before any
array is built)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

__all__ = [
    "CPU_FLAGS", "CACHE_MAX_BYTES", "default_xla_flags", "host_devices", "compile_cache_dir",
    "repair_cache", "compile_cache", "enable_x64",
]  # fmt: skip

#: XLA options the CLI turns on unless ``XLA_FLAGS`` already sets them: 512-bit vectors
#: (AVX-512 machines; a hint elsewhere), ~13 % faster closed loops; LLVM at -O2 instead of
#: -O3, ~20 % less compile time for the same speed and the same numbers (README,
#: "Performance")
CPU_FLAGS = {"xla_cpu_prefer_vector_width": "512", "xla_backend_optimization_level": "2"}


def default_xla_flags() -> None:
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


def compile_cache() -> None:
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


def host_devices() -> None:
    """One XLA CPU device per core (read when JAX creates its CPU backend), unless
    ``XLA_FLAGS`` sets a count: the chunk runner (:func:`jaxquad.jobs.run_chunks`) then keeps
    every core busy, one worker thread each, on one compiled program."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()


def enable_x64(dtype: str) -> None:
    """Switch JAX to 64-bit types when a command runs in ``float64`` (the entry point's
    precision step, before any array is built); ``float32`` leaves the flag as it is."""
    if dtype == "float64":
        import jax

        if not jax.config.jax_enable_x64:
            jax.config.update("jax_enable_x64", True)
