"""DuckDB views over the pool's Parquet files, and a guarded read-only query runner."""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
import math
import os
import re
import uuid
from collections.abc import Sequence
from pathlib import Path

import duckdb
import pyarrow as pa

from .schema import TABLES

CATALOG_NAME = "catalog.duckdb"
_READ_PRAGMAS = {
    "table_info",
    "show",
    "show_tables",
    "show_tables_expanded",
    "database_list",
    "database_size",
    "version",
    "platform",
    "functions",
    "storage_info",
}
_FORBIDDEN = ("COPY", "ATTACH", "DETACH", "INSTALL", "LOAD", "EXPORT", "IMPORT", "CHECKPOINT")
_FORBIDDEN_RE = re.compile(r"\b(" + "|".join(_FORBIDDEN) + r")\b", re.IGNORECASE)
# string literals, quoted identifiers and comments, removed before the keyword scan
_QUOTED_RE = re.compile(r"'(?:[^']|'')*'|\"(?:[^\"]|\"\")*\"|--[^\n]*|/\*.*?\*/", re.DOTALL)


class ReadOnlyQueryError(ValueError):
    """A user query that `vlmvac sql` refuses because it could change something."""


def sql_literal(text: str) -> str:
    """`text` as a single-quoted SQL string literal."""
    return "'" + text.replace("'", "''") + "'"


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


def table_glob(root: str | os.PathLike, name: str) -> Path:
    """The absolute glob of table `name`'s partition files."""
    return Path(root).resolve() / "pool" / name / "run_id=*" / "day=*" / "*.parquet"


def has_files(root: str | os.PathLike, name: str) -> bool:
    """Whether table `name` has at least one partition file."""
    return next((Path(root) / "pool" / name).glob("run_id=*/day=*/*.parquet"), None) is not None


def table_select(root: str | os.PathLike, name: str) -> str:
    """A SELECT over table `name`'s files, or a typed empty SELECT when it has none yet."""
    if has_files(root, name):
        glob = sql_literal(str(table_glob(root, name)))
        return f"SELECT * FROM read_parquet({glob}, hive_partitioning=false, union_by_name=true)"
    cols = ", ".join(f'CAST(NULL AS {duck_type(f.type)}) AS "{f.name}"' for f in TABLES[name])
    return f"SELECT {cols} WHERE false"


def create_views(
    con: duckdb.DuckDBPyConnection, root: str | os.PathLike, temp: bool, only_in: str = ""
) -> None:
    """Create (or replace) one view per pool table on `con`.

    With `only_in` (a query), only the tables it names: binding a view reads every file's schema.
    """
    kind = "TEMP VIEW" if temp else "VIEW"
    for name in TABLES:
        if only_in and not re.search(rf"\b{name}\b", only_in, re.IGNORECASE):
            continue
        con.execute(f'CREATE OR REPLACE {kind} "{name}" AS {table_select(root, name)}')


def refresh_catalog(root: str | os.PathLike) -> Path:
    """Write `root/catalog.duckdb` with a view per table (atomically replacing the old file).

    Views over globs see new days without a refresh; refresh after a table's first write.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    final = root / CATALOG_NAME
    tmp = root / f".{CATALOG_NAME}.{uuid.uuid4().hex}.tmp"
    for p in (tmp, Path(f"{tmp}.wal")):
        p.unlink(missing_ok=True)
    try:
        con = duckdb.connect(str(tmp))
        try:
            create_views(con, root, temp=False)
            con.execute("CHECKPOINT")
        finally:
            con.close()
        os.replace(tmp, final)
    finally:
        for p in (tmp, Path(f"{tmp}.wal")):
            p.unlink(missing_ok=True)
    return final


def strip_quoted(sql: str) -> str:
    """`sql` with string literals, quoted identifiers and comments blanked out."""
    return _QUOTED_RE.sub(" ", sql)


def _inner_of_explain(query: str) -> str:
    return re.sub(r"^\s*EXPLAIN\s+(ANALY[SZ]E\s+)?", "", query, flags=re.IGNORECASE)


def check_readonly(query: str) -> duckdb.Statement:
    """The single read-only statement in `query`; raise ReadOnlyQueryError for anything else."""
    statements = duckdb.extract_statements(query)
    if len(statements) != 1:
        raise ReadOnlyQueryError(f"vlmvac sql runs exactly one statement, got {len(statements)}")
    stmt = statements[0]
    refuse = f"vlmvac sql is read-only: {stmt.type.name} statements are refused"
    kind = stmt.type
    if kind == duckdb.StatementType.EXPLAIN:
        inner = duckdb.extract_statements(_inner_of_explain(stmt.query))
        if len(inner) != 1 or inner[0].type != duckdb.StatementType.SELECT:
            raise ReadOnlyQueryError("vlmvac sql is read-only: EXPLAIN only of a SELECT")
    elif kind == duckdb.StatementType.PRAGMA:
        m = re.match(r"\s*PRAGMA\s+(\w+)", stmt.query, re.IGNORECASE)
        if not m or m.group(1).lower() not in _READ_PRAGMAS:
            raise ReadOnlyQueryError(
                f"vlmvac sql is read-only: only PRAGMA {', '.join(sorted(_READ_PRAGMAS))}"
            )
    elif kind != duckdb.StatementType.SELECT:
        raise ReadOnlyQueryError(
            refuse + " (use SELECT, WITH ... SELECT, EXPLAIN, DESCRIBE, SHOW or PRAGMA table_info)"
        )
    bad = _FORBIDDEN_RE.search(strip_quoted(stmt.query))
    if bad:
        raise ReadOnlyQueryError(f"vlmvac sql is read-only: {bad.group(1).upper()} is refused")
    return stmt


def query_readonly(root: str | os.PathLike, sql: str) -> tuple[list[str], list[tuple]]:
    """Run ONE read-only statement against the pool tables; return (columns, rows).

    Uses a throwaway in-memory DuckDB with fresh views (so the catalog file is never locked),
    file access limited to the pool directory and the configuration locked.
    """
    stmt = check_readonly(sql)
    pool_dir = Path(root).resolve() / "pool"
    con = duckdb.connect(":memory:")
    try:
        con.execute(f"SET allowed_directories=[{sql_literal(str(pool_dir) + os.sep)}]")
        con.execute("SET enable_external_access=false")
        create_views(con, root, temp=True)
        con.execute("SET lock_configuration=true")
        rel = con.sql(stmt.query)
        if rel is None:
            return [], []
        return list(rel.columns), rel.fetchall()
    finally:
        con.close()


def _jsonable(v: object) -> object:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, (dt.datetime, dt.date, dt.time)):
        return v.isoformat()
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if v is None or isinstance(v, (str, int, bool)):
        return v
    return str(v)


def _cell(v: object, max_width: int = 60) -> str:
    if v is None:
        text = "NULL"
    elif isinstance(v, float):
        text = f"{v:.6g}"
    elif isinstance(v, (list, tuple, dict)):
        text = json.dumps(_jsonable(v))
    else:
        text = str(v)
    text = text.replace("\n", "\\n")
    return text if len(text) <= max_width else text[: max_width - 3] + "..."


def format_result(columns: Sequence[str], rows: Sequence[tuple], fmt: str = "table") -> str:
    """Render a query result as aligned text ("table"), "csv" (with header) or "json"."""
    if fmt == "json":
        return json.dumps(
            [dict(zip(columns, map(_jsonable, r), strict=True)) for r in rows], indent=1
        )
    if fmt == "csv":
        out = io.StringIO()
        w = csv.writer(out, lineterminator="\n")
        w.writerow(columns)
        for r in rows:
            w.writerow(
                "" if v is None else json.dumps(_jsonable(v)) if isinstance(v, (list, dict)) else v
                for v in r
            )
        return out.getvalue()
    if fmt != "table":
        raise ValueError(f"unknown format {fmt!r}; choose table, csv or json")
    cells = [[_cell(v) for v in r] for r in rows]
    widths = [max([len(c)] + [len(r[i]) for r in cells]) for i, c in enumerate(columns)]
    numeric = [
        bool(rows) and all(isinstance(r[i], (int, float)) or r[i] is None for r in rows)
        for i in range(len(columns))
    ]

    def line(vals: Sequence[str]) -> str:
        return "  ".join(
            v.rjust(w) if num else v.ljust(w)
            for v, w, num in zip(vals, widths, numeric, strict=True)
        ).rstrip()

    parts = [line(columns), "  ".join("-" * w for w in widths)]
    parts += [line(r) for r in cells]
    parts.append(f"({len(rows)} row{'' if len(rows) == 1 else 's'})")
    return "\n".join(parts)
