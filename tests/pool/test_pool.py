"""Experience pool: Parquet partitions, schema checks, images, catalog views, read-only SQL."""

from __future__ import annotations

import csv
import io
import json
import threading
from pathlib import Path

import cv2
import duckdb
import numpy as np
import pyarrow as pa
import pytest
from pool_rows import NOW, RUN, sample_rows

from vlmvac.pool import (
    TABLES,
    CorruptImageError,
    DamagedPartitionError,
    ImageStore,
    OldLayoutError,
    Pool,
    ReadOnlyQueryError,
    SchemaError,
    StorageError,
    decode_image_file,
    format_result,
    list_column_to_numpy,
    migrate_layout,
    query_readonly,
    refresh_catalog,
    to_table,
)
from vlmvac.pool import store as store_mod


@pytest.fixture(params=["local", "s3"])
def pool(request: pytest.FixtureRequest, tmp_path: Path) -> Pool:
    """A pool in a local folder, and the same in a bucket on moto's loopback S3 server."""
    if request.param == "s3":
        return Pool(request.getfixturevalue("s3_storage"))
    return Pool(tmp_path / "storage")


@pytest.mark.slow
@pytest.mark.parametrize("table", list(TABLES))
def test_round_trip(pool: Pool, table: str) -> None:
    day = 0 if table == "runs" else 3
    rows = sample_rows(table, 4, day)
    path = pool.write_day(table, RUN, day, rows)
    assert (
        path
        == pool.dir / table / "robot_id=robot-0" / f"run_id={RUN}" / f"day={day}" / "part-0.parquet"
    )
    got = pool.read(table)
    assert got.schema == TABLES[table]
    assert got.num_rows == 4
    assert got.column("run_id").to_pylist() == [RUN] * 4
    assert got.column("day").to_pylist() == [day] * 4
    if table == "experiences":
        assert got.column("boxes").to_pylist()[0] == list(range(8))
        emb = list_column_to_numpy(got, "embedding", 384)
        assert emb.shape == (4, 384) and emb.dtype == np.float32
        np.testing.assert_array_equal(emb[:, 0], [0, 1, 2, 3])
    if table in ("daily_metrics", "runs"):
        assert got.column("created_at").to_pylist() == [NOW] * 4


def test_rewrite_replaces_the_day(pool: Pool) -> None:
    pool.write_day("frames", RUN, 1, sample_rows("frames", 5, 1))
    pool.write_day("frames", RUN, 2, sample_rows("frames", 2, 2))
    pool.write_day("frames", RUN, 1, sample_rows("frames", 3, 1))
    got = pool.read("frames", day=1)
    assert got.column("frame_id").to_pylist() == ["d1-f0", "d1-f1", "d1-f2"]
    path = pool.write_day("frames", RUN, 1, [])
    assert path.exists()
    assert pool.read("frames", day=1).num_rows == 0
    assert pool.read("frames").num_rows == 2  # day 2 untouched


def test_failed_write_keeps_old_partition(pool: Pool, monkeypatch: pytest.MonkeyPatch) -> None:
    if pool.remote:
        pytest.skip("local temp files: see test_s3_writes_are_single_objects")
    pool.write_day("buffer", RUN, 1, sample_rows("buffer", 4, 1))

    def boom(src: object, dst: object) -> None:
        assert Path(str(src)).stat().st_size > 0  # the temp file was fully written
        raise OSError("disk gone")

    monkeypatch.setattr(store_mod.os, "replace", boom)
    with pytest.raises(OSError, match="disk gone"):
        pool.write_day("buffer", RUN, 1, sample_rows("buffer", 1, 1))
    monkeypatch.undo()
    assert pool.read("buffer").num_rows == 4
    part_dir = pool.partition_path("buffer", RUN, 1).parent
    assert [p.name for p in part_dir.iterdir()] == ["part-0.parquet"]  # no temp file left


def test_schema_errors_name_table_and_column(pool: Pool) -> None:
    rows = sample_rows("experiences", 2)
    del rows[1]["status"]
    rows[0].pop("status")
    with pytest.raises(SchemaError, match=r"experiences: missing required column 'status'"):
        to_table("experiences", rows)
    rows = sample_rows("experiences", 3)
    rows[2]["count"] = "three"
    with pytest.raises(SchemaError, match=r"experiences: column 'count' .*'three'.* row 2"):
        pool.write_day("experiences", RUN, 1, rows)
    rows = sample_rows("frames", 1)
    rows[0]["colour"] = "red"
    with pytest.raises(SchemaError, match=r"frames: unknown column.*colour"):
        to_table("frames", rows)
    rows = sample_rows("frames", 2)
    rows[1]["gate_score"] = None
    with pytest.raises(
        SchemaError, match=r"frames: column 'gate_score' must not be null \(row 1\)"
    ):
        to_table("frames", rows)
    with pytest.raises(SchemaError, match="unknown pool table 'frame'"):
        to_table("frame", [])
    bad = pa.Table.from_pylist(sample_rows("buffer", 1))
    bad = bad.set_column(bad.schema.get_field_index("seed"), "seed", pa.array(["zero"]))
    with pytest.raises(SchemaError, match=r"buffer: column 'seed'"):
        to_table("buffer", bad)
    assert not pool.dir.exists() or pool.read("experiences").num_rows == 0


def test_nullable_columns_default_and_keys_filled(pool: Pool) -> None:
    row = {
        "method": "replay",
        "seed": 1,
        "frame_id": "f",
        "image_sha": "ab",
        "status": "failed",
        "error": "timeout",
    }
    pool.write_day("experiences", RUN, 2, [row])
    got = pool.read("experiences").to_pylist()[0]
    assert got["run_id"] == RUN and got["day"] == 2
    assert got["item"] is None and got["embedding"] is None
    with pytest.raises(ValueError, match="day"):
        pool.write_day("experiences", RUN, 3, [{**row, "day": 2}])
    with pytest.raises(ValueError, match="bad run_id"):
        pool.write_day("frames", "../evil", 1, [])
    metrics = sample_rows("daily_metrics", 1)[0]
    del metrics["created_at"]
    assert to_table("daily_metrics", [metrics]).column("created_at")[0].as_py() is not None


@pytest.mark.slow
def test_read_orders_by_run_and_numeric_day(pool: Pool) -> None:
    for day in (10, 2, 1):
        pool.write_day("buffer", RUN, day, sample_rows("buffer", 2, day))
    pool.write_day("buffer", "naive-s0", 5, sample_rows("buffer", 1, 5, run="naive-s0"))
    got = pool.read("buffer", run_id=RUN)
    assert got.column("day").to_pylist() == [1, 1, 2, 2, 10, 10]
    assert got.column("frame_id").to_pylist()[:3] == ["d1-f0", "d1-f1", "d2-f0"]
    assert pool.read("buffer").column("run_id").to_pylist()[0] == "naive-s0"
    assert pool.read("buffer", day=5).column("run_id").to_pylist() == ["naive-s0"]
    assert pool.read("buffer", run_id=RUN, day=10).num_rows == 2
    assert pool.read("buffer", run_id=RUN, day=3).num_rows == 0
    assert pool.read("frames").num_rows == 0  # no files yet: empty, typed
    assert pool.read("frames").schema == TABLES["frames"]


def test_runs_days_delete_and_sql(pool: Pool) -> None:
    for day in (1, 2, 3):
        pool.write_day("daily_metrics", RUN, day, sample_rows("daily_metrics", 1, day))
    pool.write_day("daily_metrics", RUN, 4, [])  # empty partition: not a day with metrics
    pool.write_day("runs", "naive-s1", 0, sample_rows("runs", 1, run="naive-s1"))
    assert pool.runs() == ["naive-s1", RUN]
    assert pool.days(RUN) == [1, 2, 3]
    assert pool.delete_day("daily_metrics", RUN, 2)
    assert not pool.delete_day("daily_metrics", RUN, 2)
    assert pool.days(RUN) == [1, 3]
    t = pool.sql("SELECT day, f1 FROM daily_metrics WHERE run_id = ? ORDER BY day", [RUN])
    assert t.column("day").to_pylist() == [1, 3]
    assert pool.sql("SELECT count(*) AS n FROM frames").column("n").to_pylist() == [0]


@pytest.mark.slow
def test_threads(pool: Pool) -> None:
    errors: list[BaseException] = []

    def work(day: int) -> None:
        try:
            for _ in range(3):
                pool.write_day("frames", RUN, day, sample_rows("frames", 5, day))
                pool.read("frames", day=day)
                pool.sql("SELECT count(*) FROM frames")
        except BaseException as e:  # noqa: BLE001
            errors.append(e)

    threads = [threading.Thread(target=work, args=(d,)) for d in range(1, 5)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert pool.read("frames").num_rows == 20


def rgb(seed: int, shape: tuple[int, int] = (24, 32)) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (*shape, 3), dtype=np.uint8)


def test_image_store_dedup_and_round_trip(tmp_path: Path) -> None:
    store = ImageStore(tmp_path)
    img = rgb(0)
    sha = store.put(img)
    path = store.path(sha)
    assert path == tmp_path / "images" / sha[:2] / f"{sha}.png"
    mtime = path.stat().st_mtime_ns
    assert store.put(img.copy()) == sha
    assert path.stat().st_mtime_ns == mtime  # not rewritten
    assert len(list((tmp_path / "images").rglob("*.png"))) == 1
    np.testing.assert_array_equal(store.get(sha), img)
    assert store.exists(sha)
    assert store.put(rgb(1)) != sha
    flat = img.reshape(32, 24, 3)  # same bytes, other shape: another image
    assert store.put(flat) != sha
    with pytest.raises(KeyError):
        store.get("0" * 64)
    with pytest.raises(ValueError, match="uint8"):
        store.put(img.astype(np.float32))


def test_decode_image_file(tmp_path: Path) -> None:
    red_bgr = np.zeros((8, 10, 3), np.uint8)
    red_bgr[..., 2] = 255
    cv2.imwrite(str(tmp_path / "red.jpg"), red_bgr)
    img = decode_image_file(tmp_path / "red.jpg")
    assert img.shape == (8, 10, 3) and img.dtype == np.uint8
    assert img[..., 0].mean() > 240 and img[..., 2].mean() < 15  # RGB order
    ok, png = cv2.imencode(".png", red_bgr)
    cases = {
        "empty.png": b"",
        "garbage.jpg": b"not an image at all",
        "truncated.png": png.tobytes()[: len(png) // 2],
    }
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(CorruptImageError, match=name) as e:
            decode_image_file(tmp_path / name)
        assert isinstance(e.value, ValueError)
    with pytest.raises(CorruptImageError, match="unreadable"):
        decode_image_file(tmp_path / "missing.png")


def test_catalog_views_queryable(tmp_path: Path) -> None:
    root = tmp_path / "storage"
    path = refresh_catalog(root)  # no data at all yet
    con = duckdb.connect(str(path), read_only=True)
    for name, schema in TABLES.items():
        assert con.sql(f"SELECT count(*) FROM {name}").fetchall() == [(0,)]
        assert con.sql(f"SELECT * FROM {name}").columns == schema.names
    con.close()
    pool = Pool(root)
    pool.write_day("frames", RUN, 1, sample_rows("frames", 3, 1))
    refresh_catalog(root)
    con = duckdb.connect(str(path), read_only=True)
    con.execute(f"SET file_search_path='{root}'")  # the views name files relative to the root
    refresh_catalog(root)  # a reader holding the file open does not block a refresh
    pool.write_day("frames", RUN, 2, sample_rows("frames", 2, 2))  # globs see new days
    assert con.sql("SELECT count(*) FROM frames").fetchall() == [(5,)]
    assert con.sql("SELECT count(*) FROM experiences").fetchall() == [(0,)]
    con.close()


@pytest.mark.parametrize(
    "sql",
    [
        "INSERT INTO frames SELECT * FROM frames",
        "CREATE TABLE x AS SELECT 1",
        "DROP VIEW frames",
        "COPY frames TO 'out.csv'",
        "ATTACH 'other.duckdb'",
        "INSTALL httpfs",
        "LOAD httpfs",
        "EXPORT DATABASE 'dump'",
        "SET threads = 1",
        "SELECT 1; DROP VIEW frames",
        "EXPLAIN ANALYZE INSERT INTO frames SELECT * FROM frames",
        "PRAGMA enable_profiling",
        "WITH a AS (SELECT 1) INSERT INTO frames SELECT * FROM a",
        "SELECT * FROM frames /* then */ ; COPY frames TO 'x'",
    ],
)
def test_readonly_refuses(tmp_path: Path, sql: str) -> None:
    with pytest.raises(ReadOnlyQueryError, match="vlmvac sql"):
        query_readonly(tmp_path, sql)


def test_readonly_accepts_reads(tmp_path: Path) -> None:
    pool = Pool(tmp_path)
    pool.write_day("experiences", RUN, 1, sample_rows("experiences", 3, 1))
    cols, rows = query_readonly(tmp_path, "SELECT day, count(*) AS n FROM experiences GROUP BY day")
    assert cols == ["day", "n"] and rows == [(1, 3)]
    sql = "WITH e AS (SELECT * FROM experiences) SELECT item FROM e WHERE item != 'copy' LIMIT 1"
    assert query_readonly(tmp_path, sql)[1] == [("nail",)]
    assert query_readonly(tmp_path, "SELECT count(*) FROM frames")[1] == [(0,)]
    assert query_readonly(tmp_path, "DESCRIBE buffer")[1][0][0] == "robot_id"
    assert ("frames",) in query_readonly(tmp_path, "SHOW TABLES")[1]
    assert query_readonly(tmp_path, "PRAGMA table_info('runs')")[1]
    assert query_readonly(tmp_path, "EXPLAIN SELECT * FROM frames")[1]
    with pytest.raises(duckdb.Error):  # files outside the pool stay out of reach
        query_readonly(tmp_path, "SELECT * FROM read_csv('/etc/passwd')")


def test_format_result() -> None:
    cols = ["day", "item", "emb"]
    rows = [(1, "nail", [0.5, 1.0]), (10, None, None)]
    text = format_result(cols, rows, "table").splitlines()
    assert text[0].split() == cols and set(text[1].replace(" ", "")) == {"-"}
    assert text[2].startswith("  1  nail") and "NULL" in text[3]
    assert text[-1] == "(2 rows)"
    parsed = list(csv.reader(io.StringIO(format_result(cols, rows, "csv"))))
    assert parsed == [cols, ["1", "nail", "[0.5, 1.0]"], ["10", "", ""]]
    assert json.loads(format_result(cols, rows, "json")) == [
        {"day": 1, "item": "nail", "emb": [0.5, 1.0]},
        {"day": 10, "item": None, "emb": None},
    ]
    with pytest.raises(ValueError, match="unknown format"):
        format_result(cols, rows, "xml")


@pytest.mark.slow
def test_robot_scope(pool: Pool) -> None:
    other = Pool(pool.root, robot_id="robot-1")
    mine = Pool(pool.root, robot_id="robot-0")
    mine.write_day("frames", RUN, 1, sample_rows("frames", 2, 1))
    # the same run id on another robot is another partition, not a rewrite
    rows = [{**r, "robot_id": "robot-1"} for r in sample_rows("frames", 3, 1)]
    path = other.write_day("frames", RUN, 1, rows)
    assert "robot_id=robot-1" in str(path)
    assert mine.read("frames").num_rows == 2 and other.read("frames").num_rows == 3
    assert other.read("frames", run_id=RUN, day=1).num_rows == 3
    assert set(Pool(pool.root).read("frames").column("robot_id").to_pylist()) == {
        "robot-0",
        "robot-1",
    }
    assert other.days(RUN, "frames") == [1] and other.runs() == [RUN]
    assert Pool(pool.root, robot_id="robot-2").runs() == []
    by_robot = mine.sql("SELECT robot_id, count(*) AS n FROM frames GROUP BY 1 ORDER BY 1")
    assert by_robot.to_pylist() == [
        {"robot_id": "robot-0", "n": 2},
        {"robot_id": "robot-1", "n": 3},
    ]
    with pytest.raises(ValueError, match="robot_id"):
        other.write_day("frames", RUN, 2, sample_rows("frames", 1, 2))  # rows say robot-0
    # an unscoped pool writes to the robot the rows name
    Pool(pool.root).write_day(
        "buffer", RUN, 1, [{**r, "robot_id": "robot-1"} for r in sample_rows("buffer", 1)]
    )
    assert other.read("buffer").num_rows == 1 and mine.read("buffer").num_rows == 0
    # a rewrite of one robot's day leaves the other robot's rows alone
    mine.write_day("frames", RUN, 1, sample_rows("frames", 1, 1))
    assert mine.read("frames").num_rows == 1 and other.read("frames").num_rows == 3


def test_s3_writes_are_single_objects(s3_storage: str, monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    from s3 import BUCKET, list_keys

    from vlmvac.storage import RemotePath

    pool = Pool(s3_storage)
    pool.write_day("buffer", RUN, 1, sample_rows("buffer", 4, 1))
    pool.write_day("buffer", RUN, 1, sample_rows("buffer", 2, 1))  # replaced, not appended
    assert pool.read("buffer").num_rows == 2
    prefix = s3_storage.removeprefix(f"s3://{BUCKET}/")
    keys = list_keys(os.environ["AWS_ENDPOINT_URL"], prefix)
    assert keys == [f"{prefix}/pool/buffer/robot_id=robot-0/run_id={RUN}/day=1/part-0.parquet"]

    def boom(self: RemotePath, data: bytes) -> None:
        raise OSError("connection reset")

    with monkeypatch.context() as m:  # undo() would also drop the fixture's AWS_* variables
        m.setattr(RemotePath, "write_bytes", boom)
        with pytest.raises(OSError, match="connection reset"):
            pool.write_day("buffer", RUN, 1, sample_rows("buffer", 5, 1))
    assert pool.read("buffer").num_rows == 2  # the old partition is whole
    assert list_keys(os.environ["AWS_ENDPOINT_URL"], prefix) == keys


@pytest.mark.slow
def test_s3_images_checkpoints_and_guarded_sql(s3_storage: str) -> None:
    from vlmvac.pool import check_storage
    from vlmvac.storage import RemotePath, location

    root = location(s3_storage)
    assert isinstance(root, RemotePath) and str(root) == s3_storage
    store = ImageStore(s3_storage)
    img = np.random.default_rng(0).integers(0, 255, (6, 5, 3), dtype=np.uint8)
    sha = store.put(img)
    assert store.put(img.copy()) == sha and len(root.glob("images/*/*.png")) == 1
    np.testing.assert_array_equal(store.get(sha), img)
    with pytest.raises(KeyError, match="not in"):
        store.get("ab" * 32)
    with pytest.raises(StorageError, match="holds nothing"):
        check_storage(root / "nothing-here")
    pool = Pool(s3_storage)
    pool.write_day("experiences", RUN, 1, sample_rows("experiences", 3, 1))
    assert pool.refresh_catalog() is None and not (root / "catalog.duckdb").exists()
    cols, rows = query_readonly(s3_storage, "SELECT day, count(*) FROM experiences GROUP BY 1")
    assert rows == [(1, 3)]
    assert query_readonly(s3_storage, "SELECT * FROM frames", limit=1).rows == []
    with pytest.raises(ReadOnlyQueryError):
        query_readonly(s3_storage, "COPY experiences TO 'x.csv'")
    # only the pool's prefix is readable, even inside the same bucket
    with pytest.raises(duckdb.Error, match="disabled by configuration|Permission"):
        query_readonly(s3_storage, f"SELECT * FROM read_parquet('{root / 'images'}/*/*.png')")
    # a damaged partition is named by its URL
    bad = pool.partition_path("experiences", RUN, 1)
    bad.write_bytes(b"PAR1 not really")
    with pytest.raises(DamagedPartitionError, match="run_id=replay-s0/day=1") as e:
        query_readonly(s3_storage, "SELECT count(*) FROM experiences")
    assert str(e.value.path) == str(bad)


def test_a_storage_of_the_layout_before_robots_is_migrated_to_robot_0(tmp_path: Path) -> None:
    old = tmp_path / "pool" / "frames" / f"run_id={RUN}" / "day=1" / "part-0.parquet"
    old.parent.mkdir(parents=True)
    rows = [{k: v for k, v in r.items() if k != "robot_id"} for r in sample_rows("frames", 3)]
    legacy = to_table("frames", [{**r, "robot_id": "x"} for r in rows]).drop(["robot_id"])
    import pyarrow.parquet as pq

    pq.write_table(legacy, old)
    ckpt = tmp_path / "checkpoints" / RUN / "day-1.pt"
    ckpt.parent.mkdir(parents=True)
    ckpt.write_bytes(b"weights")
    with pytest.raises(OldLayoutError, match="vlmvac migrate --storage"):
        Pool(tmp_path)
    assert migrate_layout(tmp_path).moved == 1
    pool = Pool(tmp_path)
    got = pool.read("frames")
    assert got.num_rows == 3 and set(got.column("robot_id").to_pylist()) == {"robot-0"}
    assert not old.exists() and not old.parent.parent.exists()
    assert (tmp_path / "checkpoints" / "robot-0" / RUN / "day-1.pt").read_bytes() == b"weights"
    assert not ckpt.parent.exists()
