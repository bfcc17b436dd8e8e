"""A tidy column table of plain NumPy arrays with atomic CSV export (no pandas needed)."""

from __future__ import annotations

import csv
import dataclasses

import numpy as np

from jaxquad.jobs.files import atomic_write

__all__ = ["Table", "read_csv"]

_INT_COLUMNS = ("seed", "gain_index", "n_runs", "n_diverged", "point", "n_seeds")
_STR_COLUMNS = ("controller", "set")


@dataclasses.dataclass(frozen=True, eq=False)
class Table:
    """A tidy column table of plain numpy arrays (no pandas)."""

    data: dict[str, np.ndarray]

    @property
    def columns(self) -> tuple[str, ...]:
        return tuple(self.data)

    def __len__(self) -> int:
        return len(next(iter(self.data.values()))) if self.data else 0

    def __getitem__(self, column: str) -> np.ndarray:
        return self.data[column]

    def rows(self) -> np.ndarray:
        """The table as a numpy structured array, one record per row."""
        out = np.empty(len(self), dtype=[(c, a.dtype) for c, a in self.data.items()])
        for c, a in self.data.items():
            out[c] = a
        return out

    def to_csv(self, path) -> None:
        """Write CSV atomically (a temp file in the same folder, then rename). Floats
        round-trip (9 significant digits for float32, 17 for float64); bools as 0/1."""
        cells = []
        for a in self.data.values():
            if a.dtype.kind in "US":  # labels (e.g. a controller name); no commas
                cells.append(a.astype(str))
            elif a.dtype == bool or np.issubdtype(a.dtype, np.integer):
                cells.append(np.char.mod("%d", a.astype(np.int64)))
            else:
                cells.append(np.char.mod("%.9g" if a.dtype == np.float32 else "%.17g", a))
        lines = [",".join(self.columns)] + [",".join(r) for r in zip(*cells, strict=True)]
        atomic_write(path, "\n".join(lines) + "\n")


def read_csv(path) -> dict[str, np.ndarray]:
    """Read a table written by :meth:`Table.to_csv`: float64 columns, except int64 for
    ``seed``, ``gain_index``, ``n_runs``, ``n_diverged``, ``point``, ``n_seeds``, bool for
    ``diverged`` and str for ``controller`` and ``set``."""
    with open(path, newline="") as f:
        header, *body = list(csv.reader(f))
    cols = zip(*body, strict=True) if body else [()] * len(header)
    out = {}
    for name, vals in zip(header, cols, strict=True):
        if name in _STR_COLUMNS:
            out[name] = np.asarray(vals, str)
        elif name in _INT_COLUMNS or name == "diverged":
            out[name] = np.asarray(vals, np.int64).astype(bool if name == "diverged" else np.int64)
        else:
            out[name] = np.asarray(vals, np.float64)
    return out
