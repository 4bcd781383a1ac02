"""The pool's tables in object storage, read through pyarrow's native client: one listing a table.

A query's view of a table is an Arrow dataset of that table's partition files, found by listing
`pool/<table>/` alone (never `images/` or another table) and read by DuckDB through Arrow, with
projection and filters pushed down and the files fetched in parallel by the C++ client. The
table's schema comes from `TABLES`, so no file is opened until a query reads it.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from typing import Any

import duckdb
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from vlmvac.storage import RemotePath, arrow_filesystem

from .damage import DamagedPartitionError, file_problem, files_named, same_file_key
from .layout import PART, StorageError
from .schema import TABLES

# a partition file relative to its table's prefix: the one layout the pool writes
_PARTITION = re.compile(r"robot_id=([^/]+)/run_id=([^/]+)/day=(\d+)/" + re.escape(PART))
# strings of few values: read as Arrow dictionaries, which DuckDB groups and filters without
# materialising a string per row (a GROUP BY run_id over 8M rows costs half as much)
_FEW_VALUES = frozenset(
    ("robot_id", "run_id", "method", "room", "source", "status", "item", "action", "floor")
    + ("model", "prompt_version", "energy_source", "feature")
)
# Object storage answers small GETs in tens of milliseconds (AWS's S3 performance guide), so
# a column chunk a few MiB past another is cheaper fetched in the same request: Arrow turns the
# latency and a per-connection bandwidth (assumed 100 MiB/s) into how far apart two reads may be
# and still be merged (5 MiB here, against 8 KiB by default).
FIRST_BYTE_MS = 50
BANDWIDTH_MIB_S = 100


def _format(name: str) -> tuple[ds.ParquetFileFormat, pa.Schema]:
    """The Parquet format and Arrow schema table `name` is scanned with."""
    fields = [
        pa.field(f.name, pa.dictionary(pa.int32(), f.type), f.nullable)
        if f.name in _FEW_VALUES and pa.types.is_string(f.type)
        else f
        for f in TABLES[name]
    ]
    dictionary = [f.name for f in fields if pa.types.is_dictionary(f.type)]
    options = ds.ParquetReadOptions(dictionary_columns=dictionary)
    cache = pa.CacheOptions.from_network_metrics(FIRST_BYTE_MS, BANDWIDTH_MIB_S)
    scan = ds.ParquetFragmentScanOptions(pre_buffer=True, cache_options=cache)
    fmt = ds.ParquetFileFormat(read_options=options, default_fragment_scan_options=scan)
    return fmt, pa.schema(fields)


def list_prefix(fs: Any, prefix: str) -> list[Any]:
    """Every object under `prefix` (one paginated LIST without delimiters on S3)."""
    import pyarrow.fs as pafs

    return fs.get_file_info(pafs.FileSelector(prefix, recursive=True, allow_not_found=True))


def table_files(root: RemotePath, name: str) -> list[Any]:
    """The partition files of table `name` (FileInfo, with sizes), by robot, run and day."""
    fs = arrow_filesystem(root.protocol)
    prefix = f"{root.path}/pool/{name}"
    found = []
    for info in list_prefix(fs, prefix):
        m = _PARTITION.fullmatch(info.path[len(prefix) + 1 :])
        if m and info.size is not None:
            found.append(((m.group(1), m.group(2), int(m.group(3))), info))
    return [info for _, info in sorted(found, key=lambda kv: kv[0])]


def table_dataset(root: RemotePath, name: str) -> ds.Dataset:
    """Table `name` as an Arrow dataset of its listed files (sizes known: no HEAD per file)."""
    fs = arrow_filesystem(root.protocol)
    fmt, schema = _format(name)
    fragments = [
        fmt.make_fragment(info.path, filesystem=fs, file_size=info.size)
        for info in table_files(root, name)
    ]
    return ds.FileSystemDataset(fragments, schema, fmt, fs)


def check_remote(root: RemotePath) -> RemotePath:
    """`root` if objects lie under it; StorageError otherwise (listing at most one page)."""
    import pyarrow.fs as pafs

    fs = arrow_filesystem(root.protocol)
    try:
        info = fs.get_file_info(root.path)
    except OSError as e:
        why = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise StorageError(
            f"cannot reach {root}: {why} (check AWS_ENDPOINT_URL and the AWS credentials)"
        ) from None
    if info.type != pafs.FileType.Directory:
        raise StorageError(
            f"storage {root} holds nothing (or its bucket is missing or unreachable): check "
            "--storage and AWS_ENDPOINT_URL (or run `vlmvac backfill` first)"
        )
    return root


def create_remote_views(
    con: duckdb.DuckDBPyConnection, root: RemotePath, names: Iterable[str]
) -> dict[str, ds.Dataset]:
    """A temp view per table in `names` over its Arrow dataset; the datasets, by table."""
    made = {}
    for name in names:
        made[name] = table_dataset(root, name)
        con.from_arrow(made[name]).create_view(name, replace=True)
    return made


def remote_damage(
    root: RemotePath, exc: BaseException, datasets: dict[str, ds.Dataset]
) -> DamagedPartitionError | None:
    """The damaged file behind error `exc` of a query over `datasets`, or None.

    A file named in the message is read again to be sure; otherwise each file's footer is read
    (this is the error path only).
    """
    named = {same_file_key(p) for p in files_named(str(exc))}
    for data in datasets.values():
        for path in data.files:
            if same_file_key(path) in named:
                why = _unreadable(data.filesystem, path)
                if why:
                    return DamagedPartitionError(f"{root.protocol}://{path}", why)
    for data in datasets.values():
        for path in data.files:
            why = _unreadable(data.filesystem, path)
            if why:
                return DamagedPartitionError(f"{root.protocol}://{path}", why)
    return None


def _unreadable(fs: Any, path: str) -> str:
    """Why the Parquet file at `path` cannot be read, whole, as its table's ("" when it reads,
    or is gone)."""

    def whole() -> pa.Schema:
        with fs.open_input_file(path) as f:
            return pq.ParquetFile(f).read().schema

    parts = path.split("/")
    return file_problem(whole, parts[-5] if len(parts) >= 5 else "") or ""
