"""Damaged partition files: found from a DuckDB error, or by reading footers, and named."""

from __future__ import annotations

import io
import os
import re
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq

from vlmvac.errors import ClearError
from vlmvac.storage import RemotePath, StoragePath, location

from .layout import PART, partition_glob
from .schema import TABLES

# a partition file named in a DuckDB or pyarrow error message (absolute, or relative to the
# storage root)
_FILE_IN_MESSAGE = re.compile(
    r"""['"]((?:[^'"]*/)?pool/[^'"/]+/robot_id=[^'"/]+/run_id=[^'"/]+/day=\d+/"""
    + re.escape(PART)
    + r""")['"]"""
)
# the file a DamagedPartitionError names, repeated by a failing view's error() unquoted
_FILE_IN_DAMAGE = re.compile(
    r"damaged pool file (.+?/pool/[^/]+/robot_id=[^/]+/run_id=[^/]+/day=\d+/"
    + re.escape(PART)
    + r") \(table "
)
# DuckDB errors that a damaged file (not a user's SQL) can raise while scanning
_SCAN_ERRORS = (
    duckdb.IOException,
    duckdb.InvalidInputException,
    duckdb.InternalException,
    duckdb.SerializationException,
)


class DamagedPartitionError(ClearError, RuntimeError):
    """A pool partition file that cannot be read: the error names the file, table, robot, run
    and day."""

    def __init__(self, path: str | os.PathLike | RemotePath, reason: str) -> None:
        self.path = location(path)
        self.reason = reason
        parts = self.path.parts
        whole = len(parts) >= 5
        self.table = parts[-5] if whole else "?"
        self.robot_id = parts[-4].removeprefix("robot_id=") if whole else "?"
        self.run_id = parts[-3].removeprefix("run_id=") if whole else "?"
        self.day = parts[-2].removeprefix("day=") if whole else "?"
        super().__init__(
            f"damaged pool file {self.path} (table {self.table}, run {self.run_id}, "
            f"day {self.day}, robot {self.robot_id}): {reason}; move it out of the pool and "
            "re-run that day"
        )


def files_named(message: str) -> list[str]:
    """The partition files an error message names, as written there (fsspec names an object
    without its `s3://`)."""
    return [m.group(1) for rx in (_FILE_IN_MESSAGE, _FILE_IN_DAMAGE) for m in rx.finditer(message)]


def same_file_key(path: str | os.PathLike | RemotePath) -> str:
    """`path` as two names of one file compare equal: no protocol, no `.` or `//`."""
    if isinstance(path, RemotePath):
        return path.path
    text = os.fspath(path)
    _, sep, rest = text.partition("://")
    return rest.strip("/") if sep else os.path.normpath(text)


def damage_named(
    exc: BaseException, damaged: Iterable[DamagedPartitionError]
) -> DamagedPartitionError | None:
    """The one of `damaged` whose file error `exc` names, by the whole path: day=1 is never
    day=10, nor `/pool/...` the end of `/old/pool/...`."""
    named = {same_file_key(p) for p in files_named(str(exc))}
    return next((d for d in damaged if same_file_key(d.path) in named), None)


def damage_of(
    root: str | os.PathLike | RemotePath, exc: BaseException, tables: Sequence[str] = ()
) -> DamagedPartitionError | None:
    """The damaged partition file behind DuckDB error `exc`, or None when it is not about one.

    A file named in the message is checked; otherwise, for errors a scan can raise, the files of
    `tables` are read until one fails (this is the error path only).
    """
    root = location(root)
    message = str(exc)
    reason = message.splitlines()[0] if message else type(exc).__name__
    m = _FILE_IN_MESSAGE.search(message)
    if m:
        path = location(m.group(1))
        if isinstance(root, RemotePath) and not isinstance(path, RemotePath):
            path = RemotePath(f"{root.protocol}://{path}")  # fsspec names objects without s3://
        path = path if path.is_absolute() else root / path
        if root.resolve() / "pool" not in path.resolve().parents:
            return None
        problem = _unreadable(path)
        return DamagedPartitionError(path, reason) if problem else None
    if not (isinstance(exc, _SCAN_ERRORS) or type(exc) is duckdb.Error):
        return None
    for name in tables:
        for path in sorted(root.glob(partition_glob(name)), key=str):
            problem = _unreadable(path)
            if problem:
                return DamagedPartitionError(path, problem)
    return None


def _unreadable(path: StoragePath) -> str:
    """Why the Parquet file at `path` cannot be read as its table's ("" when it reads, or is
    gone)."""
    try:
        if not path.is_file():
            return ""
        data = io.BytesIO(path.read_bytes()) if isinstance(path, RemotePath) else path
        table = pq.ParquetFile(data).read()
    except FileNotFoundError:
        return ""
    except (OSError, pa.ArrowException) as e:
        return str(e).splitlines()[0] if str(e) else type(e).__name__
    name = path.parts[-5] if len(path.parts) >= 5 else ""
    return schema_problem(name, table.schema) if name in TABLES else ""


# the key columns every partition file holds (older files may lack other columns: null then)
_KEYS = ("robot_id", "run_id", "day")


def _same_type(got: pa.DataType, want: pa.DataType) -> bool:
    """Whether a file's column type reads as the table's (large or dictionary strings alike)."""
    if pa.types.is_dictionary(got):
        got = got.value_type
    if pa.types.is_large_string(got):
        got = pa.string()
    if pa.types.is_large_list(got) or pa.types.is_list(got):
        return pa.types.is_list(want) and _same_type(got.value_type, want.value_type)
    return got == want


def schema_problem(name: str, schema: pa.Schema) -> str:
    """Why a partition file with `schema` is not one of table `name` ("" when it is): a column
    the table does not have, a key column missing, or a column of another type."""
    want = TABLES[name]
    unknown = [c for c in schema.names if want.get_field_index(c) < 0]
    if unknown:
        more = f" and {len(unknown) - 3} more" if len(unknown) > 3 else ""
        return f"not a file of table {name} (it has {', '.join(unknown[:3])}{more})"
    missing = [k for k in _KEYS if k not in schema.names]
    if missing:
        return f"not a file of table {name} (it has no {', '.join(missing)})"
    for f in schema:
        expected = want.field(f.name).type
        if not _same_type(f.type, expected):
            return f"its column {f.name} holds {f.type} where table {name} has {expected}"
    return ""


# path -> (inode, mtime, size, problem): a file is read once per version, however often read
_CHECKED: dict[str, tuple[int, int, int, str]] = {}


def file_schema_problem(path: Path, name: str) -> str:
    """`schema_problem` of the local partition file at `path` from its footer, remembered per
    file version ("" when gone, or when its footer does not read: the scan reports that)."""
    try:
        st = path.stat()
    except FileNotFoundError:
        return ""
    version = (st.st_ino, st.st_mtime_ns, st.st_size)
    seen = _CHECKED.get(str(path))
    if seen is not None and seen[:3] == version:
        return seen[3]
    try:
        problem = schema_problem(name, pq.read_schema(path))
    except (OSError, pa.ArrowException):
        problem = ""
    _CHECKED[str(path)] = (*version, problem)
    return problem


def check_schemas(name: str, files: Sequence[Path]) -> None:
    """DamagedPartitionError for the first of table `name`'s local partition `files` that is
    not one of its files (another table's, a foreign file, a column of another type)."""
    for path in files:
        problem = file_schema_problem(path, name)
        if problem:
            raise DamagedPartitionError(path, problem)


def check_partitions(
    root: str | os.PathLike | RemotePath, run_id: str = "*", tables: Sequence[str] = ()
) -> None:
    """DamagedPartitionError for the first pool file of `run_id` (every run: "*") whose Parquet
    footer does not read, or is not its table's: a truncated, overwritten or foreign file,
    found before anything runs."""
    root = location(root)
    for name in tables or TABLES:
        for path in sorted(root.glob(partition_glob(name, run_id)), key=str):
            problem = file_problem(lambda path=path: _footer_schema(path), name)
            if problem:  # None: replaced between the glob and the read
                raise DamagedPartitionError(path, problem)


def _footer_schema(path: Path | RemotePath) -> pa.Schema:
    """The Arrow schema in the Parquet footer of a local or remote file."""
    if isinstance(path, RemotePath):
        with path.fs.open(path.path, "rb") as f:
            return pq.read_metadata(f).schema.to_arrow_schema()
    return pq.read_metadata(path).schema.to_arrow_schema()


def file_problem(read: Callable[[], pa.Schema], name: str) -> str | None:
    """Why a partition file of table `name` is not one of its files: why `read` (its schema,
    from the footer or the whole file) failed, or `schema_problem`; "" when it is, None when
    the file is gone."""
    try:
        schema = read()
    except FileNotFoundError:
        return None
    except (OSError, pa.ArrowException) as e:
        return str(e).splitlines()[0] if str(e) else type(e).__name__
    return schema_problem(name, schema) if name in TABLES else ""
