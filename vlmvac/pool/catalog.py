"""DuckDB views over the pool's Parquet files: one per table, and the `catalog.duckdb` file."""

from __future__ import annotations

import os
import re
import uuid
from pathlib import Path

import duckdb
import pyarrow as pa

from vlmvac.storage import RemotePath, location, space_checked, sql_path

from .damage import DamagedPartitionError, check_schemas, damage_of
from .layout import has_files, partition_glob, sql_literal, table_glob
from .schema import TABLES

CATALOG_NAME = "catalog.duckdb"


def duck_type(typ: pa.DataType) -> str:
    """The DuckDB type name of a pool column's Arrow type."""
    if pa.types.is_list(typ):
        return duck_type(typ.value_type) + "[]"
    if pa.types.is_timestamp(typ):
        return "TIMESTAMPTZ" if typ.tz else "TIMESTAMP"
    names = {
        pa.string(): "VARCHAR",
        pa.int64(): "BIGINT",
        pa.float64(): "DOUBLE",
        pa.float32(): "FLOAT",
        pa.bool_(): "BOOLEAN",
    }
    if typ not in names:
        raise TypeError(f"no DuckDB type for {typ}")
    return names[typ]


def table_select(root: str | os.PathLike | RemotePath, name: str, relative: bool = False) -> str:
    """A SELECT over table `name`'s files, or a typed empty SELECT when it has none yet.

    `relative` names the files relative to the storage root (resolved via `file_search_path`).
    """
    if has_files(root, name):
        glob = partition_glob(name) if relative else sql_path(table_glob(root, name))
        return (
            f"SELECT * FROM read_parquet({sql_literal(glob)}, "
            "hive_partitioning=false, union_by_name=true)"
        )
    return empty_select(name)


def empty_select(name: str) -> str:
    """A SELECT of no rows with table `name`'s columns and types."""
    cols = ", ".join(f'CAST(NULL AS {duck_type(f.type)}) AS "{f.name}"' for f in TABLES[name])
    return f"SELECT {cols} WHERE false"


def _failing_select(name: str, message: str) -> str:
    """A SELECT with table `name`'s columns that raises `message` whenever it is read.

    Every column and the filter call error(), so no projection or filter pushdown can answer a
    query from it without raising (only schema queries such as DESCRIBE do).
    """
    fail = f"error({sql_literal(message)})"
    cols = ", ".join(f'CAST({fail} AS {duck_type(f.type)}) AS "{f.name}"' for f in TABLES[name])
    return f"SELECT {cols} FROM range(1) WHERE {fail} IS NULL"


def tables_in(query: str) -> list[str]:
    """The pool tables whose names appear anywhere in `query` as a word.

    Quoted identifiers ("frames") and strings (PRAGMA table_info('frames')) count too: naming a
    table needlessly costs a listing, missing one would read it as empty.
    """
    return [name for name in TABLES if re.search(rf"\b{name}\b", query, re.IGNORECASE)]


def create_views(
    con: duckdb.DuckDBPyConnection,
    root: str | os.PathLike | RemotePath,
    temp: bool,
    only_in: str = "",
    relative: bool = False,
    others_empty: bool = False,
) -> dict[str, DamagedPartitionError]:
    """Create (or replace) one view per pool table on `con`; the damaged tables, by name.

    With `only_in` (a query), only the tables it names: binding a view reads every file's schema.
    `others_empty` gives the tables it does not name a typed empty view (SHOW TABLES lists every
    table without opening a file). A table with a damaged file gets a view that fails with that
    file's name when it is read, so queries that do not touch it still run.
    """
    kind = "TEMP VIEW" if temp else "VIEW"
    root = location(root)
    damaged = {}
    named = tables_in(only_in) if only_in else list(TABLES)
    for name in TABLES if others_empty else []:
        if name not in named:
            con.execute(f'CREATE OR REPLACE {kind} "{name}" AS {empty_select(name)}')
    for name in named:
        try:
            if not isinstance(root, RemotePath):  # a union of files would hide a foreign one
                check_schemas(name, sorted(root.glob(partition_glob(name))))
            con.execute(
                f'CREATE OR REPLACE {kind} "{name}" AS {table_select(root, name, relative)}'
            )
        except DamagedPartitionError as err:
            damaged[name] = err
        except duckdb.Error as e:
            err = damage_of(root, e, [name])
            if err is None:
                raise
            damaged[name] = err
        if name in damaged:
            failing = _failing_select(name, str(damaged[name]))
            con.execute(f'CREATE OR REPLACE {kind} "{name}" AS {failing}')
    return damaged


def refresh_catalog(root: str | os.PathLike | RemotePath) -> Path | None:
    """Write `root/catalog.duckdb` with a view per table (atomically replacing the old file).

    Views over globs see new days without a refresh; refresh after a table's first write. The
    views name their files relative to the storage root, so a copied storage folder reads its own
    files: open it from that folder, or `SET file_search_path` to it. For object storage
    (s3://...) nothing is written and None is returned: a DuckDB file cannot be opened in a
    bucket, and its views would need the fsspec filesystem registered anyway; use `vlmvac sql`
    or `Pool.sql` there.
    """
    root = location(root)
    if isinstance(root, RemotePath):
        return None
    root.mkdir(parents=True, exist_ok=True)
    final = root / CATALOG_NAME
    tmp = root / f".{CATALOG_NAME}.{uuid.uuid4().hex}.tmp"
    for p in (tmp, Path(f"{tmp}.wal")):
        p.unlink(missing_ok=True)
    with space_checked(final):
        try:
            con = duckdb.connect(str(tmp))
            try:
                con.execute(f"SET file_search_path={sql_literal(str(root.resolve()))}")
                create_views(con, root, temp=False, relative=True)
                con.execute("CHECKPOINT")
            finally:
                con.close()
            os.replace(tmp, final)
        finally:
            for p in (tmp, Path(f"{tmp}.wal")):
                p.unlink(missing_ok=True)
    return final
