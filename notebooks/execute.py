"""Execute the notebooks (jupytext py:percent sources) into .ipynb files with their outputs.

    python notebooks/execute.py --out out/notebooks            # full size (make notebooks)
    python notebooks/execute.py --fast --out /tmp/nb 01_*.py   # JAXQUAD_FAST=1 (the tests)

The kernel is ``python3`` of this interpreter's environment (ipykernel), started in
``notebooks/`` with the repository root first on ``PYTHONPATH``, so the notebooks import
jaxquad from this checkout. A cell error stops that notebook; the partly executed notebook
is still written, and the exit status is 1.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def sources() -> list[Path]:
    """The notebooks, in order: ``notebooks/NN_*.py``."""
    return sorted(HERE.glob("[0-9][0-9]_*.py"))


def kernel_env(fast: bool, extra: dict | None = None) -> dict:
    env = dict(os.environ)
    env.pop("JAX_ENABLE_X64", None)  # the notebooks' own choice (float32), not the caller's
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    env["JAXQUAD_FAST"] = "1" if fast else "0"
    env.update(extra or {})
    return env


def execute(
    src: Path,
    out: Path,
    *,
    fast: bool,
    env: dict | None = None,
    timeout: int = 1800,
    append: str | None = None,
):
    """Execute ``src`` into ``out`` (.ipynb); returns ``(notebook, seconds)``. ``env``:
    extra kernel environment; ``append``: code of one more cell run last. Raises
    ``nbclient.exceptions.CellExecutionError`` on the first failing cell (``out`` written)."""
    import jupytext
    import nbformat
    from nbclient import NotebookClient

    nb = jupytext.read(src)
    if append is not None:
        nb.cells.append(nbformat.v4.new_code_cell(append))
    client = NotebookClient(
        nb,
        timeout=timeout,
        kernel_name="python3",
        resources={"metadata": {"path": str(src.parent)}},
    )
    t0 = time.perf_counter()
    try:
        client.execute(env=kernel_env(fast, env))
    finally:
        out.parent.mkdir(parents=True, exist_ok=True)
        nbformat.write(nb, out)
    return nb, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("notebooks", nargs="*", help="sources (default: notebooks/NN_*.py)")
    ap.add_argument("--out", required=True, type=Path, help="folder for the executed .ipynb")
    ap.add_argument("--fast", action="store_true", help="JAXQUAD_FAST=1: the small size")
    args = ap.parse_args(argv)
    from nbclient.exceptions import CellExecutionError

    status = 0
    for src in [Path(p).resolve() for p in args.notebooks] or sources():
        dest = args.out / (src.stem + ".ipynb")
        try:
            _, secs = execute(src, dest, fast=args.fast)
            print(f"{src.name}: {secs:.0f} s -> {dest}", flush=True)
        except CellExecutionError as err:
            print(f"{src.name}: FAILED -> {dest}\n{err}", file=sys.stderr, flush=True)
            status = 1
    return status


if __name__ == "__main__":
    sys.exit(main())
