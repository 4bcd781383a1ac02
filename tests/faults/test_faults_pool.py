"""The pool when its files lie (issues 11, 20): stray, copied, damaged and half-written partitions."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import duckdb
import pyarrow.parquet as pq
import pytest
from fixtures.faults import truncate

from flows.cli import main
from vlmvac.pool import (
    DamagedPartitionError,
    Pool,
    StorageError,
    query_readonly,
    refresh_catalog,
)

# ---------------------------------------------------------------- storage that lies


def test_a_stray_file_in_a_partition_is_not_counted(storage: Path) -> None:
    part = (
        storage
        / "pool"
        / "experiences"
        / "robot_id=robot-0"
        / "run_id=replay-s0"
        / "day=1"
        / "part-0.parquet"
    )
    q = "SELECT count(*) FROM experiences"
    before = (query_readonly(storage, q)[1], Pool(storage).read("experiences").num_rows)
    shutil.copy(part, part.with_name("part-0 (copy).parquet"))
    shutil.copy(part, part.parent.parent / "stray.parquet")
    (part.parent / "notes.parquet").write_text("not parquet at all")
    pool = Pool(storage)
    assert query_readonly(storage, q)[1] == before[0] == [(12,)]
    assert pool.read("experiences").num_rows == before[1] == 12
    assert pool.sql(q).column(0).to_pylist() == [12]
    assert pool.read("experiences", run_id="replay-s0", day=1).num_rows == 3
    metrics = (
        storage
        / "pool"
        / "daily_metrics"
        / "robot_id=robot-0"
        / "run_id=naive-s0"
        / "day=2"
        / "part-0.parquet"
    )
    shutil.copy(metrics, metrics.with_name("part-0 (copy).parquet"))
    from vlmvac.analysis.load import load_metrics

    assert len(load_metrics(storage)) == 4  # Table I's rows: 2 runs x 2 days, the copy ignored


def test_a_copied_storage_folder_reads_its_own_files(
    storage: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    refresh_catalog(storage)
    copy = tmp_path / "copy"
    shutil.copytree(storage, copy)
    Pool(copy).delete_day("experiences", "naive-s0", 2)  # the copy now differs: 9 rows, not 12
    catalog_sql = duckdb.connect(str(copy / "catalog.duckdb"), read_only=True)
    views = catalog_sql.execute("SELECT sql FROM duckdb_views() WHERE NOT internal").fetchall()
    catalog_sql.close()
    assert views and not any(str(storage.resolve()) in v for (v,) in views)
    monkeypatch.chdir(copy)  # how the README says to open it: from inside the folder
    con = duckdb.connect(str(copy / "catalog.duckdb"), read_only=True)
    assert con.execute("SELECT count(*) FROM experiences").fetchall() == [(9,)]
    con.close()
    con = duckdb.connect(str(copy / "catalog.duckdb"), read_only=True)
    con.execute(f"SET file_search_path='{storage}'")  # or pointed at a folder explicitly
    assert con.execute("SELECT count(*) FROM experiences").fetchall() == [(12,)]
    con.close()
    assert query_readonly(copy, "SELECT count(*) FROM experiences")[1] == [(9,)]
    assert query_readonly(storage, "SELECT count(*) FROM experiences")[1] == [(12,)]


@pytest.mark.parametrize("kind", ["missing", "file"])
def test_a_storage_that_is_not_a_folder_is_one_clear_line(
    tmp_path: Path, capsys: pytest.CaptureFixture, kind: str
) -> None:
    bad = tmp_path / "typo"
    if kind == "file":
        bad.write_text("not a storage")
    with pytest.raises(StorageError, match="storage .*typo"):
        query_readonly(bad, "SELECT 1")
    for argv in (["sql", "SELECT count(*) FROM frames"], ["report"]):
        assert main([*argv, "--storage", str(bad)]) == 2
        cap = capsys.readouterr()
        assert cap.out == "" and len(cap.err.strip().splitlines()) == 1
        assert str(bad) in cap.err and ("does not exist" in cap.err or "is a file" in cap.err)
    assert bad.exists() == (kind == "file") and not (tmp_path / "typo" / "pool").exists()


def test_a_damaged_partition_names_itself_only_where_it_is_read(
    storage: Path, capsys: pytest.CaptureFixture
) -> None:
    bad = (
        storage
        / "pool"
        / "experiences"
        / "robot_id=robot-0"
        / "run_id=naive-s0"
        / "day=2"
        / "part-0.parquet"
    )
    truncate(bad)
    assert query_readonly(storage, "SELECT 42")[1] == [(42,)]
    assert query_readonly(storage, "SELECT count(*) FROM frames")[1] == [(16,)]
    assert ("experiences",) in query_readonly(storage, "SHOW TABLES")[1]
    for q in (
        "SELECT count(*) FROM experiences",
        "SELECT item FROM experiences WHERE run_id = 'replay-s0'",
    ):
        with pytest.raises(DamagedPartitionError, match="run_id=naive-s0/day=2") as e:
            query_readonly(storage, q)
        assert "table experiences, run naive-s0, day 2" in str(e.value)
    assert main(["sql", "SELECT count(*) FROM experiences", "--storage", str(storage)]) == 1
    err = capsys.readouterr().err
    assert str(bad) in err and "Traceback" not in err
    pool = Pool(storage)
    # the other run's reads (build-buffer reads by run) still work; the damaged run's say why
    assert pool.read("experiences", run_id="replay-s0").num_rows == 6
    assert pool.read("experiences", run_id="naive-s0", day=1).num_rows == 3
    assert pool.read("experiences", day=1).num_rows == 6
    with pytest.raises(DamagedPartitionError, match="naive-s0"):
        pool.read("experiences", run_id="naive-s0")
    with pytest.raises(DamagedPartitionError, match="naive-s0"):
        pool.read("experiences", day=2)  # every run's day 2
    with pytest.raises(DamagedPartitionError):
        pool.read("experiences")
    with pytest.raises(DamagedPartitionError):
        pool.sql("SELECT count(*) FROM experiences")
    assert pool.sql("SELECT count(*) AS n FROM frames").column("n").to_pylist() == [16]
    refresh_catalog(storage)  # the nightly catalog refresh does not fail on it either
    assert pool.read("daily_metrics").num_rows == 4


def test_an_error_names_the_damaged_partition_by_its_whole_path(tmp_path: Path) -> None:
    from vlmvac.pool.damage import damage_named
    from vlmvac.storage import RemotePath

    def part(root: object, day: int) -> str:
        return f"{root}/pool/frames/robot_id=robot-0/run_id=replay-s0/day={day}/part-0.parquet"

    one, ten = (DamagedPartitionError(part(tmp_path, d), "truncated") for d in (1, 10))
    # the failing view of a damaged table repeats its error; DuckDB's own errors quote the file
    assert (
        damage_named(duckdb.InvalidInputException(f"Invalid Input Error: {ten}"), [one, ten]) is ten
    )
    assert (
        damage_named(duckdb.InvalidInputException(f"Invalid Input Error: {one}"), [ten, one]) is one
    )
    quoted = duckdb.IOException(f"No magic bytes found at end of file '{part(tmp_path, 10)}'")
    assert damage_named(quoted, [one]) is None and damage_named(quoted, [one, ten]) is ten
    dotted = duckdb.IOException(f"No magic bytes found at end of file '{part(tmp_path / '.', 1)}'")
    assert damage_named(dotted, [ten, one]) is one
    # a file under another root that ends with the damaged one's path is not it
    moved = duckdb.IOException(f"file '{part(Path('/old') / str(tmp_path).lstrip('/'), 1)}'")
    assert damage_named(moved, [one]) is None
    s3 = DamagedPartitionError(RemotePath(part("s3://b", 1)), "truncated")
    fsspec = duckdb.IOException(f"Could not open Parquet input source '{part('b', 1)}'")
    assert damage_named(fsspec, [s3]) is s3
    pa_error = duckdb.IOException(f"Could not open Parquet input source '{part('ab', 1)}'")
    assert damage_named(pa_error, [s3]) is None


def test_damage_inside_a_file_is_found_when_a_scan_fails(storage: Path) -> None:
    bad = (
        storage
        / "pool"
        / "frames"
        / "robot_id=robot-0"
        / "run_id=replay-s0"
        / "day=1"
        / "part-0.parquet"
    )
    data = bytearray(bad.read_bytes())
    for i in range(4, len(data) // 2):  # data pages garbled, the footer intact
        data[i] = 0xA5
    bad.write_bytes(bytes(data))
    with pytest.raises(DamagedPartitionError, match="run_id=replay-s0/day=1"):
        query_readonly(storage, "SELECT max(room), sum(gate_score) FROM frames")
    assert query_readonly(storage, "SELECT count(*) FROM experiences")[1] == [(12,)]


def _replaced(bad: Path, how: str) -> None:
    """The partition file at `bad` replaced by a whole Parquet file that is not its table's."""
    import pyarrow as pa

    if how == "foreign":
        pq.write_table(pa.table({"a": [1, 2], "b": ["x", "y"]}), bad)
    elif how == "day as text":
        t = pq.read_table(bad)
        day = pa.array(["one"] * t.num_rows)
        pq.write_table(t.set_column(t.schema.get_field_index("day"), "day", day), bad)
    elif how == "another table's":
        shutil.copy(bad.parents[4] / "frames" / bad.relative_to(bad.parents[3]), bad)
    elif how == "no keys":
        pq.write_table(pq.read_table(bad).drop_columns(["run_id", "day"]), bad)


@pytest.mark.parametrize(
    ("how", "says"),
    [
        ("foreign", "not a file of table experiences (it has a, b)"),
        ("day as text", "its column day holds string where table experiences has int64"),
        ("another table's", "not a file of table experiences (it has height, width"),
        ("no keys", "not a file of table experiences (it has no run_id, day)"),
    ],
)
def test_a_partition_of_another_schema_is_damage_where_it_is_read(
    storage: Path, how: str, says: str, capsys: pytest.CaptureFixture
) -> None:
    from vlmvac.pool import check_partitions

    bad = storage / "pool/experiences/robot_id=robot-0/run_id=naive-s0/day=2/part-0.parquet"
    _replaced(bad, how)
    for q in ("SELECT day, count(*) FROM experiences GROUP BY 1", "FROM experiences"):
        with pytest.raises(DamagedPartitionError, match="run_id=naive-s0/day=2") as e:
            query_readonly(storage, q)
        assert says in str(e.value) and "table experiences, run naive-s0, day 2" in str(e.value)
    assert query_readonly(storage, "SELECT count(*) FROM frames")[1] == [(16,)]
    assert main(["sql", "SELECT count(*) FROM experiences", "--storage", str(storage)]) == 1
    err = capsys.readouterr().err
    assert str(bad) in err and says in err and "Traceback" not in err
    pool = Pool(storage)
    assert pool.read("experiences", run_id="replay-s0").num_rows == 6
    with pytest.raises(DamagedPartitionError, match=re.escape(says)):
        pool.read("experiences", run_id="naive-s0")
    with pytest.raises(DamagedPartitionError):
        pool.sql("SELECT count(*) FROM experiences")
    check_partitions(storage, "replay-s0")
    with pytest.raises(DamagedPartitionError, match="run naive-s0, day 2"):
        check_partitions(storage, "naive-s0")


def test_a_partition_of_an_older_schema_still_reads(storage: Path) -> None:
    part = storage / "pool/experiences/robot_id=robot-0/run_id=naive-s0/day=2/part-0.parquet"
    pq.write_table(pq.read_table(part).drop_columns(["audit", "embedding"]), part)
    rows = Pool(storage).read("experiences", run_id="naive-s0", day=2).to_pylist()
    assert len(rows) == 3 and {r["audit"] for r in rows} == {None}
    assert query_readonly(storage, "SELECT count(*) FROM experiences")[1] == [(12,)]
