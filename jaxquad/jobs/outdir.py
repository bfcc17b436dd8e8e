"""``--out DIR`` of every command: writable, new or empty, or this very job (``--resume``),
or ``--force``. Bad input raises :class:`~jaxquad.config.ConfigError` (the CLI: one line,
exit 2) before anything is written."""

from __future__ import annotations

import os
from pathlib import Path

from jaxquad.config.schema import ConfigError
from jaxquad.jobs.files import atomic_write

__all__ = ["check_writable", "check_job", "prepare_job", "CONFIG"]

#: the resolved configuration of a job directory
CONFIG = "config.toml"


def check_writable(path: str | Path) -> Path:
    """``path`` as a Path, if it is a directory or can be created in a writable one."""
    out = Path(path)
    probe = out
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise ConfigError(f"--out '{path}': '{probe}' is not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ConfigError(f"--out '{path}': directory '{probe}' is not writable")
    return out


def check_job(
    out: Path, text: str, resume: bool, force: bool, what: str, force_hint: bool = True
) -> None:
    """DIR must be new or empty, or hold this very job (``resume``: its ``config.toml`` is
    ``text``), or ``force``. ``what``: the kind of job in messages (sweep, report, tuning)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out '{out}': not a directory")
    busy = out.exists() and any(out.iterdir())
    hint = " or --force" if force_hint else ""
    if busy and not (resume or force):
        raise ConfigError(f"--out '{out}': not empty (use --resume to continue{hint})")
    if busy and resume:
        cfg_file = out / CONFIG
        if not cfg_file.exists():
            raise ConfigError(f"--resume: no {CONFIG} in '{out}' (not a {what} directory)")
        if cfg_file.read_text() != text:
            raise ConfigError(
                f"--resume: '{cfg_file}' is a different {what}"
                + (" (use --force)" if force_hint else "")
            )
    check_writable(out)


def prepare_job(out: Path, text: str, force: bool, owned=(), globs=(), chunks: bool = True):
    """Create DIR (and ``chunks/``); with ``force`` remove the files the command owns
    (``owned`` names, ``globs`` patterns, the chunk files) and nothing else; write the
    resolved ``config.toml``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if force:
        for f in [*(out / n for n in owned), *(f for g in globs for f in out.glob(g))]:
            f.unlink(missing_ok=True)
        for f in (out / "chunks").glob("*.npz") if (out / "chunks").exists() else ():
            f.unlink()
    if chunks:
        (out / "chunks").mkdir(exist_ok=True)
    atomic_write(out / CONFIG, text)
