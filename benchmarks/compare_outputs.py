"""Compare two output trees of the same runs (before / after a refactor), file by file:
bytes, except JSON fields that record time, the command line, the git revision or the
device count, and ``.npz`` files by content (their zip headers carry dates). #28's check:

    for d in before after; do   # at each revision
      jaxquad simulate --controller both --out $d/demo
      jaxquad sweep sweeps/sweep_lambda_grid.toml --out $d/sweep --quiet
      jaxquad report --controller both --seeds 256 --duration 20 --out $d/report --quiet
      jaxquad tune sweeps/tune_smoke.toml --out $d/tune --quiet
    done
    .venv/bin/python -m benchmarks.compare_outputs before after

``report.html`` shows the same run fields as ``report.json``; a byte difference there is
read by eye (``diff``) for anything but those fields.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

SKIP = {"created", "command", "git_revision", "n_local_devices", "timings", "date", "time"}
SKIP_FILES = {"timings.csv", "checkpoint.pkl"}


def _strip(x):
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if k not in SKIP and not k.endswith("_s")}
    return [_strip(v) for v in x] if isinstance(x, list) else x


def compare(a: Path, b: Path) -> list[str]:
    """The differences between trees ``a`` and ``b`` (one line each)."""
    out = []
    for fa in sorted(p for p in a.rglob("*") if p.is_file() and p.suffix != ".log"):
        rel = fa.relative_to(a)
        fb = b / rel
        if not fb.exists():
            out.append(f"missing in {b}: {rel}")
        elif fa.name in SKIP_FILES:
            continue
        elif fa.suffix == ".json":
            ja, jb = (_strip(json.loads(f.read_text())) for f in (fa, fb))
            out += [f"json {rel}: {k}" for k in sorted(set(ja) | set(jb)) if ja.get(k) != jb.get(k)]
        elif fa.suffix == ".npz":
            with np.load(fa) as za, np.load(fb) as zb:
                if za.files != zb.files or any(not np.array_equal(za[k], zb[k]) for k in za.files):
                    out.append(f"npz {rel}")
        elif fa.read_bytes() != fb.read_bytes():
            out.append(f"bytes {rel}")
    for p in sorted(b.rglob("*")):
        if p.is_file() and p.suffix != ".log" and not (a / p.relative_to(b)).exists():
            out.append(f"new in {b}: {p.relative_to(b)}")
    return out


if __name__ == "__main__":
    diffs = compare(Path(sys.argv[1]), Path(sys.argv[2]))
    print("\n".join(diffs) or "identical")
    sys.exit(1 if any(not d.startswith("new in") for d in diffs) else 0)
