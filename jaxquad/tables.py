"""Columnar outputs: the per-run tables of the long commands as Parquet files beside their
CSVs, and the loaders that read a job directory back (:func:`load_results`).

**The schema** (one for every table, :func:`write_parquet`): the column names are the
CSV's, in its order, and each column is typed by its kind alone --

* labels (``controller``, ``set``): ``string``;
* integers (``seed``, ``point``, ``n_seeds``, ...): ``int64``;
* flags (``diverged``): ``bool``;
* every other number (metrics, parameter values, ``t_diverged``): ``float64``. A float32
  run's metric is widened exactly (the float32 value itself, which the CSV's 9 significant
  digits round-trip to), ``inf`` stays ``inf`` (``t_diverged`` of a healthy run).

The file's schema metadata holds ``jaxquad.table`` (what the table is: ``sweep.results``,
``report.seeds``), ``jaxquad.set`` and ``jaxquad.order`` (a report's gain set or
controller and its position on the page) and ``jaxquad.version``. Files are written
atomically (:func:`jaxquad.jobs.files.atomic_write`) and deterministically: the same
columns give the same bytes (no timestamps), so a ``--resume`` rewrites them bit for bit.

Written today: ``results.parquet`` of ``jaxquad sweep`` / ``merge`` (one row per
controller x point x seed), ``seeds_<set>.parquet`` of ``jaxquad report`` (one row per
seed of each compared gain set or controller) and ``history.parquet``,
``validation.parquet``, ``heldout_seeds.parquet`` (and ``heldout_missions.parquet``) of
``jaxquad tune``
(:func:`jaxquad.tune.outputs.write_table`). ``pyarrow`` is a dependency; ``pandas`` is
optional (:meth:`Results.to_pandas`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxquad.jobs.files import atomic_write

__all__ = ["Results", "arrow_table", "load_results", "read_parquet", "write_parquet"]

_STR = ("controller", "set")
_TUNE = ("tune.history", "tune.validation", "tune.heldout_seeds", "tune.heldout_missions")


def _column(name: str, a: np.ndarray):
    import pyarrow as pa

    a = np.asarray(a)
    if a.dtype.kind in "US" or name in _STR:
        return pa.array(a.astype(str).tolist(), pa.string())
    if a.dtype == bool:
        return pa.array(a, pa.bool_())
    if np.issubdtype(a.dtype, np.integer):
        return pa.array(a.astype(np.int64), pa.int64())
    return pa.array(a.astype(np.float64), pa.float64())


def arrow_table(columns, metadata: dict[str, str] | None = None):
    """``columns`` (a ``{name: (N,) array}`` dict or a :class:`jaxquad.batch.Table`) as a
    ``pyarrow.Table`` of the module's schema, with ``metadata`` (str -> str) added."""
    import pyarrow as pa

    from jaxquad._version import __version__

    data = getattr(columns, "data", columns)
    table = pa.table({k: _column(k, v) for k, v in data.items()})
    meta = {"jaxquad.version": __version__, **(metadata or {})}
    return table.replace_schema_metadata({k.encode(): str(v).encode() for k, v in meta.items()})


def write_parquet(path: Path | str, columns, metadata: dict[str, str] | None = None) -> None:
    """Write ``columns`` (``{name: (N,) array}`` or a :class:`jaxquad.batch.Table`, the
    columns of the CSV beside it) to ``path`` as Parquet of the module's schema, atomically.

    The one Parquet writer of the project: the sweep's ``results.parquet`` and the report's
    ``seeds_<set>.parquet`` go through it, and so can any per-run table (the tuner's
    history, say): ``write_parquet(out / "history.parquet", table, {"jaxquad.table":
    "tune.history"})``. Zstandard-compressed, statistics on, no timestamps: the same
    columns give the same bytes."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    buf = pa.BufferOutputStream()
    pq.write_table(arrow_table(columns, metadata), buf, compression="zstd")
    atomic_write(path, buf.getvalue().to_pybytes())


def read_parquet(path: Path | str):
    """One Parquet file as a ``pyarrow.Table`` (``pyarrow.parquet.read_table``)."""
    import pyarrow.parquet as pq

    return pq.read_table(path)


class Results(dict):
    """The per-run tables of a job directory, ``{name: pyarrow.Table}`` in page order: a
    sweep's ``{"results": ...}``, a report's ``{set: ...}`` (the first the baseline every
    other is compared with), a tuner's ``{"history": ..., "validation": ...,
    "heldout_seeds": ...}``. ``kind``: ``"sweep"``, ``"report"`` or ``"tune"``; ``dir``:
    the folder."""

    kind: str = ""
    dir: Path | None = None

    @classmethod
    def from_dir(cls, path: Path | str) -> Results:
        """:func:`load_results` of ``path``."""
        return load_results(path)

    def to_pandas(self) -> dict:
        """``{name: pandas.DataFrame}`` (pandas is optional: an ImportError that says so
        when it is missing)."""
        try:
            import pandas  # noqa: F401
        except ImportError:
            raise ImportError(
                "jaxquad Results.to_pandas() needs pandas, which jaxquad does not install: "
                "pip install pandas (the tables are pyarrow.Table objects without it)"
            ) from None
        return {k: t.to_pandas() for k, t in self.items()}

    def to_numpy(self) -> dict[str, dict[str, np.ndarray]]:
        """``{name: {column: numpy array}}`` (no pandas needed)."""
        return {k: {c: t.column(c).to_numpy() for c in t.column_names} for k, t in self.items()}


def load_results(path: Path | str) -> Results:
    """The per-run tables of a ``jaxquad sweep`` or ``jaxquad report`` output folder as a
    :class:`Results` (a dict of ``pyarrow.Table``; ``.to_pandas()`` for DataFrames).

    A sweep folder gives ``{"results": table}``; a report folder one table per compared
    gain set or controller, ``{label: table}`` in the order of the page; a ``jaxquad tune``
    folder ``{"history", "validation", "heldout_seeds"}`` (the last when the test
    evaluation ran; ``heldout_missions`` with test missions). A folder with no
    such file (not a job directory, or a run still going) is a ``FileNotFoundError``."""
    d = Path(path)
    found = []
    for f in sorted(d.glob("*.parquet")):
        meta = read_parquet_schema(f)
        kind = meta.get("jaxquad.table", "")
        if kind == "sweep.results":
            found.append(("sweep", 0, "results", f))
        elif kind == "report.seeds":
            found.append(("report", int(meta.get("jaxquad.order", 0)), meta["jaxquad.set"], f))
        elif kind in _TUNE:
            found.append(("tune", _TUNE.index(kind), kind.split(".", 1)[1], f))
    if not found:
        raise FileNotFoundError(f"load_results: no jaxquad Parquet table in '{d}'")
    out = Results()
    for _, _, name, f in sorted(found, key=lambda x: (x[0], x[1], x[2])):
        out[name] = read_parquet(f)
    out.kind, out.dir = found[0][0], d
    return out


def read_parquet_schema(path: Path | str) -> dict[str, str]:
    """The jaxquad metadata of a Parquet file (``jaxquad.table``, ...), without its data."""
    import pyarrow.parquet as pq

    meta = pq.read_schema(path).metadata or {}
    return {k.decode(): v.decode() for k, v in meta.items() if k.startswith(b"jaxquad.")}
