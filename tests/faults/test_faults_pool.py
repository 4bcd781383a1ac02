"""The pool when its files lie (issues 11, 20): stray, copied, damaged and half-written partitions."""

from __future__ import annotations

import os
import re
import shutil
import threading
from pathlib import Path

import duckdb
import numpy as np
import pyarrow.parquet as pq
import pytest
from fixtures.faults import truncate
from pool_rows import RUN, old_storage, sample_rows

from flows.cli import main
from vlmvac.pool import (
    DamagedPartitionError,
    ImageStore,
    Pool,
    StorageError,
    image_sha,
    query_readonly,
    refresh_catalog,
)
from vlmvac.pool import images as images_mod
from vlmvac.pool import store as store_mod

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


# ---------------------------------------------------------------- temp files


def test_two_writers_of_one_partition_never_share_a_temp_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pool = Pool(tmp_path)
    temps: list[str] = []
    lock = threading.Lock()
    real_replace = os.replace

    def spy(src: str | os.PathLike, dst: str | os.PathLike) -> None:
        with lock:
            temps.append(str(src))
        real_replace(src, dst)

    monkeypatch.setattr(store_mod.os, "replace", spy)
    monkeypatch.setattr(images_mod.os, "replace", spy)
    image = np.full((8, 8, 3), 7, np.uint8)
    barrier = threading.Barrier(2)

    def writer(i: int) -> None:
        barrier.wait()
        for _ in range(20):
            pool.write_day("experiences", "replay-s0", 1, sample_rows("experiences", 2 + i, 1))
            ImageStore(tmp_path).put(image)

    threads = [threading.Thread(target=writer, args=(i,)) for i in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert not any(t.is_alive() for t in threads)
    parts = [t for t in temps if "part-0" in t]
    assert len(parts) == 40 and len(set(parts)) == 40
    assert len(set(temps)) == len(temps)
    assert pool.read("experiences").num_rows in (2, 3)  # one whole write won, none torn
    assert ImageStore(tmp_path).get(image_sha(image)).shape == (8, 8, 3)
    leftovers = [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]
    assert leftovers == []


# ---------------------------------------------------------------- checked up front, a full disk (issue 20)


def test_check_partitions_names_the_damaged_file_of_the_run_only(storage: Path) -> None:
    from vlmvac.pool import check_partitions

    check_partitions(storage)  # all whole
    bad = storage / "pool/daily_metrics/robot_id=robot-0/run_id=naive-s0/day=2/part-0.parquet"
    truncate(bad)
    check_partitions(storage, "replay-s0")  # another run's files are not read
    with pytest.raises(DamagedPartitionError, match="run naive-s0, day 2") as e:
        check_partitions(storage, "naive-s0")
    assert e.value.path == bad and e.value.table == "daily_metrics"
    bad.write_bytes(b"")  # emptied, as a full disk leaves a file written without fsync
    with pytest.raises(DamagedPartitionError):
        check_partitions(storage)


def test_a_full_disk_while_writing_a_partition_keeps_the_old_one_and_says_so(
    storage: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import errno

    from vlmvac.storage import StorageFull

    pool = Pool(storage)
    path = pool.partition_path("frames", "replay-s0", 1)
    before = path.read_bytes()

    def full(table, where, **kw):
        where.write(b"PAR1 partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(store_mod.pq, "write_table", full)
    with pytest.raises(StorageFull, match="no space left") as e:
        pool.write_day("frames", "replay-s0", 1, sample_rows("frames", 2, 1, "replay-s0"))
    assert str(path) in str(e.value) and e.value.errno == errno.ENOSPC
    assert path.read_bytes() == before
    assert [p.name for p in path.parent.iterdir()] == ["part-0.parquet"]  # no temp file left


def test_other_write_errors_are_not_called_a_full_disk(
    storage: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def denied(table, where, **kw):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(store_mod.pq, "write_table", denied)
    with pytest.raises(PermissionError):
        Pool(storage).write_day("frames", "replay-s0", 1, sample_rows("frames", 2, 1, "replay-s0"))


# ---------------------------------------------------------------- migrate over a current storage


def _both_layouts(root: Path) -> tuple[Path, Path]:
    """An old-layout storage whose frames day 1 also has a current partition of 8 rows:
    (the old partition, the current one)."""
    old_storage(root)
    current = root / "pool" / "frames" / "robot_id=robot-0" / f"run_id={RUN}" / "day=1"
    store_mod.write_partition(  # as a day writes it (Pool() refuses the old layout)
        current / "part-0.parquet",
        store_mod._with_keys("frames", "robot-0", RUN, 1, sample_rows("frames", 8, 1)),
    )
    old = root / "pool" / "frames" / f"run_id={RUN}" / "day=1" / "part-0.parquet"
    return old, current / "part-0.parquet"


def test_migrate_never_overwrites_a_partition_of_the_current_layout(tmp_path: Path, capsys) -> None:
    from fixtures.faults import snapshot

    root = tmp_path / "both"
    old, current = _both_layouts(root)
    before = current.read_bytes()
    assert main(["migrate", "--storage", str(root)]) == 1
    out, err = capsys.readouterr()
    assert "2 partitions moved" in out  # frames day 2 and daily_metrics day 1
    assert f"left {old}: {current} already holds other rows and is never overwritten" in err
    assert current.read_bytes() == before and old.exists()
    kept = snapshot(root)
    assert main(["migrate", "--storage", str(root)]) == 1  # again: the same, nothing touched
    assert snapshot(root) == kept and "0 partitions moved" in capsys.readouterr().out
    shutil.rmtree(old.parent.parent)  # the user keeps the current one
    assert Pool(root).read("frames", day=1).num_rows == 8


def test_migrate_finishes_an_interrupted_move_whose_copy_is_whole(tmp_path: Path) -> None:
    from vlmvac.pool import migrate_layout

    root = old_storage(tmp_path / "old")
    old = root / "pool" / "frames" / f"run_id={RUN}" / "day=1" / "part-0.parquet"
    new = (
        root / "pool" / "frames" / "robot_id=robot-0" / f"run_id={RUN}" / "day=1" / "part-0.parquet"
    )
    data = store_mod._with_keys("frames", "robot-0", RUN, 1, pq.read_table(old))
    store_mod.write_partition(new, data)  # written, then killed before the old one went
    done = migrate_layout(root)
    assert (done.moved, done.kept, done.damaged) == (3, [], []) and not old.exists()
    assert Pool(root).read("frames").num_rows == 6


def test_a_second_migrate_waits_for_the_first_or_says_so(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    import fcntl

    from fixtures.faults import snapshot

    from vlmvac.pool import migrate as migrate_mod

    root = old_storage(tmp_path / "old")
    monkeypatch.setattr(migrate_mod, "LOCK_WAIT_S", 0.3)
    with open(root / migrate_mod.LOCK_NAME, "a") as held:  # another migrate, mid-way
        fcntl.flock(held, fcntl.LOCK_EX)
        assert main(["migrate", "--storage", str(root)]) == 1
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "another `vlmvac migrate`" in err, err
        assert len(list(root.glob("pool/*/run_id=*/day=*/part-0.parquet"))) == 3  # untouched
        monkeypatch.setattr(migrate_mod, "LOCK_WAIT_S", 10.0)
        threading.Timer(0.5, held.close).start()  # the other one ends
        assert main(["migrate", "--storage", str(root)]) == 0
    assert "3 partitions moved" in capsys.readouterr().out
    (root / migrate_mod.LOCK_NAME).unlink()
    before = snapshot(root)
    assert main(["migrate", "--storage", str(root)]) == 0  # now current: nothing written at all
    assert snapshot(root) == before and "0 partitions moved" in capsys.readouterr().out


@pytest.mark.slow
def test_on_s3_a_partition_of_another_schema_is_named_when_its_scan_fails(
    s3_storage: str,
) -> None:
    import io

    import pyarrow as pa

    from vlmvac.pool import check_partitions

    pool = Pool(s3_storage)
    for run in ("replay-s0", "naive-s0"):
        pool.write_day("experiences", run, 1, sample_rows("experiences", 3, 1, run))
    bad = pool.partition_path("experiences", "naive-s0", 1)
    t = pool.read("experiences", run_id="naive-s0")
    t = t.set_column(t.schema.get_field_index("day"), "day", pa.array(["one"] * t.num_rows))
    buf = io.BytesIO()
    pq.write_table(t, buf)
    bad.write_bytes(buf.getvalue())
    says = "its column day holds string where table experiences has int64"
    with pytest.raises(DamagedPartitionError, match=says) as e:
        query_readonly(s3_storage, "SELECT day, count(*) FROM experiences GROUP BY 1")
    assert str(e.value.path) == str(bad)
    check_partitions(s3_storage, "replay-s0")
    with pytest.raises(DamagedPartitionError, match=says):
        check_partitions(s3_storage, "naive-s0")  # before a run's days
