"""The experience pool: one Parquet file per (table, robot, run, day), queried with DuckDB."""

from __future__ import annotations

import io
import os
import threading
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

import duckdb
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from vlmvac.config import DEFAULT_ROBOT, check_run_id
from vlmvac.storage import RemotePath, StoragePath, location, register, space_checked

from . import catalog
from .damage import DamagedPartitionError, check_schemas, damage_named, damage_of
from .layout import PART, check_layout, has_files, partition_glob, sql_literal, table_glob
from .schema import schema_for, to_table

if TYPE_CHECKING:
    from .images import ImageStore


def _check_day(day: int) -> int:
    if isinstance(day, bool) or not isinstance(day, int) or day < 0:
        raise ValueError(f"bad day {day!r}: expected an int >= 0")
    return day


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some filesystems refuse fsync on directories
    finally:
        os.close(fd)


def _row_robot(rows: list[dict] | pa.Table) -> str | None:
    """The one robot_id the rows carry (None when they carry none, or several)."""
    if isinstance(rows, pa.Table):
        if "robot_id" not in rows.column_names:
            return None
        found = set(rows.column("robot_id").to_pylist())
    else:
        found = {r["robot_id"] for r in rows if "robot_id" in r}
    return found.pop() if len(found) == 1 else None


def _with_keys(
    name: str, robot_id: str, run_id: str, day: int, rows: list[dict] | pa.Table
) -> pa.Table:
    """Rows with robot_id/run_id/day filled in where absent; ValueError where they disagree."""
    keys = (("robot_id", robot_id), ("run_id", run_id), ("day", day))
    if isinstance(rows, pa.Table):
        for col, val in keys:
            if col not in rows.column_names:
                rows = rows.append_column(col, pa.array([val] * rows.num_rows))
            elif rows.num_rows and not pc.all(pc.equal(rows.column(col), val)).as_py():
                raise ValueError(f"{name}: rows carry a {col} other than {val!r}")
        return to_table(name, rows)
    filled = []
    for i, row in enumerate(rows):
        for col, val in keys:
            if col in row and row[col] != val:
                raise ValueError(f"{name}: row {i} has {col}={row[col]!r}, expected {val!r}")
        filled.append({**row, "robot_id": robot_id, "run_id": run_id, "day": day})
    return to_table(name, filled)


def partition_file(
    root: StoragePath, table: str, robot_id: str | None, run_id: str, day: int
) -> StoragePath:
    """The file that holds table `table` for (robot, run_id, day) under `root` (robot-0 if None)."""
    schema_for(table)
    robot = check_run_id(robot_id or DEFAULT_ROBOT)
    run = check_run_id(run_id)
    return (
        root
        / "pool"
        / table
        / f"robot_id={robot}"
        / f"run_id={run}"
        / f"day={_check_day(day)}"
        / PART
    )


def write_partition(path: StoragePath, data: pa.Table) -> StoragePath:
    """Replace the partition file at `path` with `data` whole (temp file + os.replace, or one PUT)."""
    # dictionary-encoding float lists (embeddings) is slow and makes files bigger
    strings = [c.name for c in data.schema if pa.types.is_string(c.type)]
    if isinstance(path, RemotePath):
        buf = io.BytesIO()
        pq.write_table(data, buf, use_dictionary=strings)
        path.write_bytes(buf.getvalue())
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    # the temp name does not end in .parquet, so readers' globs never see a partial file
    tmp = path.parent / f".{PART}.{uuid.uuid4().hex}.tmp"
    try:
        with open(tmp, "wb") as f:
            pq.write_table(data, f, use_dictionary=strings)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)
    return path


class Pool:
    """Parquet tables under `root/pool/<table>/robot_id=<r>/run_id=<run>/day=<d>/part-0.parquet`.

    `root` is a folder, `file://PATH` or an fsspec URL (`s3://bucket/prefix`). Each write
    replaces a whole (robot, run, day) partition atomically (one PUT on object storage); reads
    go through DuckDB with hive partitioning off (robot_id, run_id and day are real columns).
    With `robot_id`, writes go to that robot's partitions and `read`, `runs` and `days` see only
    them; without it, reads span every robot and writes go to the robot the rows name (else
    robot-0). `sql` always spans every robot. Safe to use from several threads.
    """

    def __init__(self, root: str | os.PathLike | RemotePath, robot_id: str | None = None) -> None:
        self.root: StoragePath = location(root)
        self.dir = self.root / "pool"
        self.robot_id = check_run_id(robot_id) if robot_id is not None else None
        self._db = duckdb.connect(":memory:")
        register(self._db, self.root)
        self._lock = threading.Lock()
        if not self.remote:
            check_layout(self.root)

    def __repr__(self) -> str:
        scope = f", robot_id={self.robot_id!r}" if self.robot_id else ""
        return f"Pool({str(self.root)!r}{scope})"

    @property
    def remote(self) -> bool:
        """Whether the pool lives in object storage."""
        return isinstance(self.root, RemotePath)

    @property
    def images(self) -> ImageStore:
        """The content-addressed image store at the same root."""
        from .images import ImageStore  # OpenCV: only for those who read or write images

        return ImageStore(self.root)

    def partition_path(
        self, table: str, run_id: str, day: int, robot_id: str | None = None
    ) -> StoragePath:
        """The file that holds table `table` for (robot, run_id, day); the robot defaults to the
        pool's scope, else robot-0."""
        return partition_file(self.root, table, robot_id or self.robot_id, run_id, day)

    def write_day(
        self, table: str, run_id: str, day: int, rows: list[dict] | pa.Table
    ) -> StoragePath:
        """Validate rows and atomically replace the (robot, run_id, day) partition of `table`.

        robot_id, run_id and day are filled into rows that lack them. Zero rows still write a
        file. On object storage the partition is one PUT of the whole file.
        """
        robot = self.robot_id or _row_robot(rows) or DEFAULT_ROBOT
        path = self.partition_path(table, run_id, day, robot)
        data = _with_keys(table, robot, run_id, day, rows)
        with space_checked(path):
            return write_partition(path, data)

    def delete_day(self, table: str, run_id: str, day: int, robot_id: str | None = None) -> bool:
        """Remove the (robot, run_id, day) partition of `table`; True if there was one."""
        path = self.partition_path(table, run_id, day, robot_id)
        try:
            path.unlink()
        except FileNotFoundError:
            return False
        for d in (path.parent, path.parent.parent):
            try:
                d.rmdir()
            except OSError:
                break  # not empty (or gone): leave it
        return True

    def _cursor(self) -> duckdb.DuckDBPyConnection:
        with self._lock:
            return self._db.cursor()

    def _run(
        self, query: str, params: list | None, views: bool, tables: list[str]
    ) -> pa.Table | None:
        for attempt in (0, 1):
            cur = self._cursor()
            damaged: dict[str, DamagedPartitionError] = {}
            try:
                if views:
                    damaged = catalog.create_views(cur, self.root, temp=True, only_in=query)
                rel = cur.sql(query, params=params) if params else cur.sql(query)
                return None if rel is None else rel.to_arrow_table()
            except duckdb.Error as e:
                if isinstance(e, duckdb.IOException) and not attempt:
                    continue  # a partition removed between glob and open: retry once
                known = damage_named(e, damaged.values())
                err = known or damage_of(self.root, e, tables)
                if err is not None:
                    raise err from None
                raise
            finally:
                cur.close()
        return None

    def read(
        self,
        table: str,
        *,
        run_id: str | None = None,
        day: int | None = None,
        robot_id: str | None = None,
    ) -> pa.Table:
        """Rows of `table`, of one run, day or robot when given; by robot, run, day, write order.

        Only the partitions those keys name are read, so one run's damaged file stays out of
        another run's reads. A scoped pool reads only its own robot.
        """
        schema = schema_for(table)
        robot = self._robot(robot_id)
        run = "*" if run_id is None else check_run_id(run_id)
        when = "*" if day is None else _check_day(day)
        if not has_files(self.root, table, run, when, robot):
            return schema.empty_table()
        if not self.remote:
            files = sorted(self.root.glob(partition_glob(table, run, when, robot)))
            check_schemas(table, files)
        glob = sql_literal(str(table_glob(self.root, table, run, when, robot)))
        query = (
            f"SELECT * EXCLUDE (file_row_number) FROM read_parquet({glob}, "
            "hive_partitioning=false, union_by_name=true, file_row_number=true) "
            "ORDER BY robot_id, run_id, day, file_row_number"
        )
        out = self._run(query, None, views=False, tables=[table])
        return to_table(table, out) if out is not None else schema.empty_table()

    def _robot(self, robot_id: str | None) -> str:
        """The robot glob a read covers: the pool's own robot when scoped, else `robot_id` or "*"."""
        if robot_id is None:
            return self.robot_id or "*"
        if self.robot_id is not None and robot_id != self.robot_id:
            raise ValueError(f"{self!r} reads only robot {self.robot_id!r}, not {robot_id!r}")
        return check_run_id(robot_id)

    def sql(self, query: str, params: list | None = None) -> pa.Table:
        """Run a query against views named after the tables (meant for reads); an Arrow table."""
        out = self._run(query, params, views=True, tables=catalog.tables_in(query))
        return out if out is not None else pa.table({})

    def runs(self) -> list[str]:
        """Run ids with at least one partition file in any table (of the pool's robot if scoped)."""
        robot = self.robot_id or "*"
        found = {
            p.parent.parent.name.removeprefix("run_id=")
            for p in self.dir.glob(f"*/robot_id={robot}/run_id=*/day=*/{PART}")
        }
        return sorted(found)

    def days(self, run_id: str, table: str = "daily_metrics") -> list[int]:
        """Days of `run_id` that have rows in `table` (by default: days with daily metrics)."""
        schema_for(table)
        base = self.dir / table
        out = []
        robot = self.robot_id or "*"
        for p in base.glob(f"robot_id={robot}/run_id={check_run_id(run_id)}/day=*/{PART}"):
            try:
                if _num_rows(p) > 0:
                    out.append(int(p.parent.name.removeprefix("day=")))
            except (OSError, ValueError, pa.ArrowException):
                continue  # a partition being replaced or a stray directory
        return sorted(out)

    def refresh_catalog(self) -> Path | None:
        """Rewrite `root/catalog.duckdb` (see `catalog.refresh_catalog`; None on S3)."""
        return catalog.refresh_catalog(self.root)


def _num_rows(path: StoragePath) -> int:
    """The row count in a Parquet file's footer."""
    if isinstance(path, RemotePath):
        with path.fs.open(path.path, "rb") as f:
            return pq.read_metadata(f).num_rows
    return pq.read_metadata(path).num_rows
