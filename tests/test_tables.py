"""``jaxquad.tables``: the one Parquet schema (names of the CSV, typed by kind), its values
against the CSV beside it (read back by ``jaxquad.batch.read_csv``, by pyarrow and, where
installed, by pandas), deterministic bytes, and the loaders (``jaxquad.load_results``,
``Results.to_pandas`` with and without pandas). No JAX: tables of known numbers."""

import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import jaxquad as jq
from jaxquad.batch import Table, read_csv
from jaxquad.tables import arrow_table, load_results, write_parquet


def _table(n=7, dtype=np.float32) -> Table:
    gen = np.random.default_rng(0)
    div = np.zeros(n, bool)
    div[2] = True
    return Table(
        {
            "set": np.full(n, "tuned"),
            "controller": np.full(n, "ptcm"),
            "seed": np.arange(10, 10 + n, dtype=np.int64),
            "rmse_pos@10-80": gen.lognormal(-5, 0.3, n).astype(dtype),
            "saturated_steps@10-80": np.arange(n).astype(dtype),
            "diverged": div,
            "t_diverged": np.where(div, 3.25, np.inf).astype(dtype),
        }
    )


def test_schema_types_by_kind():
    t = arrow_table(_table(), {"jaxquad.table": "report.seeds"})
    types = {f.name: f.type for f in t.schema}
    assert types == {
        "set": pa.string(),
        "controller": pa.string(),
        "seed": pa.int64(),
        "rmse_pos@10-80": pa.float64(),
        "saturated_steps@10-80": pa.float64(),
        "diverged": pa.bool_(),
        "t_diverged": pa.float64(),
    }
    meta = t.schema.metadata
    assert meta[b"jaxquad.table"] == b"report.seeds" and meta[b"jaxquad.version"]


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_parquet_holds_the_csv_values(tmp_path, dtype):
    """Every column of the Parquet file equals the CSV's: exactly for float64 runs (17
    digits round-trip), to the run's own float32 for float32 runs (the CSV's 9 digits
    round-trip to it; the Parquet widens it exactly). Labels, seeds, flags, inf exact."""
    table = _table(dtype=dtype)
    table.to_csv(tmp_path / "t.csv")
    write_parquet(tmp_path / "t.parquet", table)
    csv = read_csv(tmp_path / "t.csv")
    pq_t = pq.read_table(tmp_path / "t.parquet")
    assert pq_t.column_names == list(csv) == list(table.columns)
    for c in csv:
        got = pq_t.column(c).to_numpy()
        if csv[c].dtype == np.float64:
            assert got.dtype == np.float64
            np.testing.assert_array_equal(got.astype(dtype), csv[c].astype(dtype), err_msg=c)
            np.testing.assert_array_equal(got, table[c].astype(np.float64), err_msg=c)
            if dtype == np.float64:
                np.testing.assert_array_equal(got, csv[c], err_msg=c)
        else:
            assert got.dtype == csv[c].dtype or csv[c].dtype.kind == "U", c
            np.testing.assert_array_equal(got.astype(csv[c].dtype), csv[c], err_msg=c)
    assert np.isinf(pq_t.column("t_diverged").to_numpy()[0])


def test_pandas_reads_the_same_values(tmp_path):
    pd = pytest.importorskip("pandas")
    table = _table(dtype=np.float64)
    table.to_csv(tmp_path / "t.csv")
    write_parquet(tmp_path / "t.parquet", table)
    frame = pd.read_parquet(tmp_path / "t.parquet")
    ref = pd.read_csv(tmp_path / "t.csv", float_precision="round_trip")
    assert list(frame.columns) == list(ref.columns)
    for c in ref.columns:
        np.testing.assert_array_equal(frame[c].to_numpy(), ref[c].to_numpy(), err_msg=c)
    assert frame["diverged"].dtype == bool and frame["seed"].dtype == np.int64


def test_bytes_are_deterministic(tmp_path):
    write_parquet(tmp_path / "a.parquet", _table())
    write_parquet(tmp_path / "b.parquet", _table())
    assert (tmp_path / "a.parquet").read_bytes() == (tmp_path / "b.parquet").read_bytes()
    assert not list(tmp_path.glob(".*.tmp"))  # atomic: no temporary file left


def _report_dir(path):
    for i, label in enumerate(["table2", "tuned", "aaa"]):  # page order, not name order
        t = _table()
        t.data["set"][:] = label
        meta = {"jaxquad.table": "report.seeds", "jaxquad.set": label, "jaxquad.order": str(i)}
        write_parquet(path / f"seeds_{label}.parquet", t, meta)
    return path


def test_load_results_of_a_report_dir(tmp_path):
    res = jq.load_results(_report_dir(tmp_path))
    assert isinstance(res, jq.Results) and res.kind == "report"
    assert list(res) == ["table2", "tuned", "aaa"]
    assert res == jq.Results.from_dir(tmp_path)
    arrays = res.to_numpy()
    np.testing.assert_array_equal(arrays["tuned"]["seed"], _table()["seed"])
    assert set(arrays["aaa"]["set"]) == {"aaa"}
    with pytest.raises(FileNotFoundError, match="no jaxquad Parquet"):
        load_results(tmp_path / "nothing")


def test_to_pandas_without_pandas_says_so(tmp_path, monkeypatch):
    res = load_results(_report_dir(tmp_path))
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas -> ImportError
    with pytest.raises(ImportError, match="needs pandas.*pip install pandas"):
        res.to_pandas()


def test_to_pandas_frames(tmp_path):
    pytest.importorskip("pandas")
    res = load_results(_report_dir(tmp_path))
    frames = res.to_pandas()
    assert list(frames) == list(res)
    for k, f in frames.items():
        np.testing.assert_array_equal(f["seed"].to_numpy(), res[k].column("seed").to_numpy())
