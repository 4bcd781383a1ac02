"""The pool's files under faults (issues 11, 20): temp files left by a killed write, a storage
checked up front, a full disk, and `vlmvac migrate` over a storage that has the current layout."""

from __future__ import annotations

import os
import shutil
import threading
from pathlib import Path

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
    image_sha,
    query_readonly,
)
from vlmvac.pool import images as images_mod
from vlmvac.pool import store as store_mod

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
