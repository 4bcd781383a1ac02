"""The experience pool: one Parquet file per (table, run, day), queried with DuckDB."""

from __future__ import annotations

import os
import re
import threading
import uuid
from pathlib import Path

import duckdb
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from . import catalog
from .images import ImageStore
from .schema import schema_for, to_table

PART = catalog.PART
_RUN_ID_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
_ORDER_OR_LIMIT = re.compile(r"\b(ORDER\s+BY|LIMIT)\b", re.IGNORECASE)
# a WHERE that starts `run_id = ? [AND day = ?]` and goes on only with AND: its partitions are known
_SCOPED_WHERE = re.compile(
    r"\s*run_id\s*=\s*\?(?P<day>\s+AND\s+day\s*=\s*\?)?(?:\s+AND\s|\s*$)", re.IGNORECASE
)
_OR = re.compile(r"\bOR\b", re.IGNORECASE)


def check_run_id(run_id: str) -> str:
    """`run_id` if it is safe as a directory name (letters, digits, . _ -), else ValueError."""
    if not isinstance(run_id, str) or not _RUN_ID_RE.fullmatch(run_id):
        raise ValueError(f"bad run_id {run_id!r}: use letters, digits, '.', '_' or '-' (not first)")
    return run_id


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


def _scope(where: str, params: list | None) -> tuple[str, int | str]:
    """The (run_id, day) globs a `Pool.read` WHERE confines its rows to ("*" where it does not).

    Reading only those partitions keeps one run's damaged file out of another run's reads.
    """
    m = _SCOPED_WHERE.match(where)
    if not m or not params or _OR.search(catalog.strip_quoted(where)):
        return "*", "*"
    run = params[0]
    if not isinstance(run, str) or not _RUN_ID_RE.fullmatch(run):
        return "*", "*"
    day = params[1] if m.group("day") and len(params) > 1 else "*"
    if isinstance(day, bool) or not (day == "*" or (isinstance(day, int) and day >= 0)):
        day = "*"
    return run, day


def _with_keys(name: str, run_id: str, day: int, rows: list[dict] | pa.Table) -> pa.Table:
    """Rows with run_id/day filled in where absent; ValueError where they disagree."""
    if isinstance(rows, pa.Table):
        for col, val in (("run_id", run_id), ("day", day)):
            if col not in rows.column_names:
                rows = rows.append_column(col, pa.array([val] * rows.num_rows))
            elif rows.num_rows and not pc.all(pc.equal(rows.column(col), val)).as_py():
                raise ValueError(f"{name}: rows carry a {col} other than {val!r}")
        return to_table(name, rows)
    filled = []
    for i, row in enumerate(rows):
        for col, val in (("run_id", run_id), ("day", day)):
            if col in row and row[col] != val:
                raise ValueError(f"{name}: row {i} has {col}={row[col]!r}, expected {val!r}")
        filled.append({**row, "run_id": run_id, "day": day})
    return to_table(name, filled)


class Pool:
    """Parquet tables under `root/pool/<table>/run_id=<run>/day=<d>/part-0.parquet`.

    Each write replaces a whole (run, day) partition atomically; reads go through DuckDB with
    hive partitioning off (run_id and day are real columns). Safe to use from several threads.
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        self.dir = self.root / "pool"
        self._db = duckdb.connect(":memory:")
        self._lock = threading.Lock()

    @property
    def images(self) -> ImageStore:
        """The content-addressed image store at the same root."""
        return ImageStore(self.root)

    def partition_path(self, table: str, run_id: str, day: int) -> Path:
        """The file that holds table `table` for (run_id, day)."""
        schema_for(table)
        return self.dir / table / f"run_id={check_run_id(run_id)}" / f"day={_check_day(day)}" / PART

    def write_day(self, table: str, run_id: str, day: int, rows: list[dict] | pa.Table) -> Path:
        """Validate rows and atomically replace the (run_id, day) partition of `table` with them.

        run_id and day are filled into rows that lack them. Zero rows still write a file.
        """
        path = self.partition_path(table, run_id, day)
        data = _with_keys(table, run_id, day, rows)
        path.parent.mkdir(parents=True, exist_ok=True)
        # the temp name does not end in .parquet, so readers' globs never see a partial file
        tmp = path.parent / f".{PART}.{uuid.uuid4().hex}.tmp"
        try:
            with open(tmp, "wb") as f:
                # dictionary-encoding float lists (embeddings) is slow and makes files bigger
                strings = [c.name for c in data.schema if pa.types.is_string(c.type)]
                pq.write_table(data, f, use_dictionary=strings)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        _fsync_dir(path.parent)
        return path

    def delete_day(self, table: str, run_id: str, day: int) -> bool:
        """Remove the (run_id, day) partition of `table`; True if there was one."""
        path = self.partition_path(table, run_id, day)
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
            damaged: dict[str, catalog.DamagedPartitionError] = {}
            try:
                if views:
                    damaged = catalog.create_views(cur, self.root, temp=True, only_in=query)
                rel = cur.sql(query, params=params) if params else cur.sql(query)
                return None if rel is None else rel.to_arrow_table()
            except duckdb.Error as e:
                if isinstance(e, duckdb.IOException) and not attempt:
                    continue  # a partition removed between glob and open: retry once
                known = next((d for d in damaged.values() if str(d) in str(e)), None)
                err = known or catalog.damage_of(self.root, e, tables)
                if err is not None:
                    raise err from None
                raise
            finally:
                cur.close()
        return None

    def read(self, table: str, where: str = "", params: list | None = None) -> pa.Table:
        """Rows of `table` filtered by an optional SQL `where` (with ? params).

        Ordered by run, day and write order, unless `where` ends in its own ORDER BY or LIMIT.
        """
        schema = schema_for(table)
        where = where.strip()
        run, day = _scope(where, params)
        if not catalog.has_files(self.root, table, run, day):
            return schema.empty_table()
        glob = catalog.sql_literal(str(catalog.table_glob(self.root, table, run, day)))
        own_order = _ORDER_OR_LIMIT.search(catalog.strip_quoted(where))
        query = (
            f"SELECT * EXCLUDE (file_row_number) FROM read_parquet({glob}, "
            "hive_partitioning=false, union_by_name=true, file_row_number=true)"
            + (f" WHERE {where}" if where else "")
            + ("" if own_order else " ORDER BY run_id, day, file_row_number")
        )
        out = self._run(query, params, views=False, tables=[table])
        return to_table(table, out) if out is not None else schema.empty_table()

    def sql(self, query: str, params: list | None = None) -> pa.Table:
        """Run a query against views named after the tables (meant for reads); an Arrow table."""
        out = self._run(query, params, views=True, tables=catalog.tables_in(query))
        return out if out is not None else pa.table({})

    def runs(self) -> list[str]:
        """Run ids with at least one partition file in any table."""
        found = {
            p.parent.parent.name.removeprefix("run_id=")
            for p in self.dir.glob(f"*/run_id=*/day=*/{PART}")
        }
        return sorted(found)

    def days(self, run_id: str, table: str = "daily_metrics") -> list[int]:
        """Days of `run_id` that have rows in `table` (by default: days with daily metrics)."""
        schema_for(table)
        base = self.dir / table / f"run_id={check_run_id(run_id)}"
        out = []
        for p in base.glob(f"day=*/{PART}"):
            try:
                if pq.read_metadata(p).num_rows > 0:
                    out.append(int(p.parent.name.removeprefix("day=")))
            except (OSError, ValueError, pa.ArrowException):
                continue  # a partition being replaced or a stray directory
        return sorted(out)

    def refresh_catalog(self) -> Path:
        """Rewrite `root/catalog.duckdb` (see `catalog.refresh_catalog`)."""
        return catalog.refresh_catalog(self.root)
