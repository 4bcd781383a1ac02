"""The read-only SQL sandbox behind `vlmvac sql`: one checked statement, locked down, stoppable."""

from __future__ import annotations

import contextlib
import os
import re
import select
import shutil
import signal
import socket
import tempfile
import threading
import time

import duckdb

from vlmvac.storage import RemotePath, location, sql_path

from .catalog import create_views, empty_select, tables_in
from .damage import DamagedPartitionError, damage_named, damage_of
from .layout import check_storage, sql_literal
from .schema import TABLES

DEFAULT_LIMIT = 10_000
DEFAULT_TIMEOUT_S = 300.0
DEFAULT_MEMORY_LIMIT = "2GB"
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
_ST = duckdb.StatementType


class ReadOnlyQueryError(ValueError):
    """A user query that `vlmvac sql` refuses because it could change something."""


class QueryStopped(RuntimeError):
    """A `vlmvac sql` query stopped by Ctrl-C or by its timeout."""


class QueryResult(tuple):
    """`(columns, rows)` of a query, with `truncated` set when the row cap cut the rows."""

    truncated: bool

    def __new__(cls, columns: list[str], rows: list[tuple], truncated: bool = False) -> QueryResult:
        self = super().__new__(cls, (columns, rows))
        self.truncated = truncated
        return self

    @property
    def columns(self) -> list[str]:
        """The column names."""
        return self[0]

    @property
    def rows(self) -> list[tuple]:
        """The rows (at most the row cap)."""
        return self[1]


def _inner_of_explain(query: str) -> str:
    return re.sub(r"^\s*EXPLAIN\s+(ANALY[SZ]E\s+)?", "", query, flags=re.IGNORECASE)


# Table functions that take a table's name (or a query) as a value: the views a query gets are
# chosen from the names it spells (`tables_in`), so those values must be spelled too.
_NAME_TAKERS = {"query_table": "query_table('experiences')", "query": "query('FROM experiences')"}
_MENTIONS_TAKER = re.compile(r"\bquery(?:_table)?\b", re.IGNORECASE)


def _table_calls(node: object) -> list[dict]:
    """The table-function calls in a serialized statement (json_serialize_sql), at any depth."""
    found = []
    if isinstance(node, dict):
        if node.get("type") == "TABLE_FUNCTION" and isinstance(node.get("function"), dict):
            found.append(node["function"])
        for value in node.values():
            found += _table_calls(value)
    elif isinstance(node, list):
        for value in node:
            found += _table_calls(value)
    return found


def _literals(expr: dict) -> list[object] | None:
    """The constant values of `expr` (a constant, or a list of constants), else None."""
    if expr.get("class") == "CONSTANT":
        return [(expr.get("value") or expr.get("literal") or {}).get("text")]
    if expr.get("class") == "FUNCTION" and expr.get("function_name") == "list_value":
        values = [_literals(a.get("expression") or {}) for a in expr.get("arguments") or []]
        return None if any(v is None for v in values) else [x for v in values for x in v]
    return None


def check_literal_tables(query: str, depth: int = 0) -> None:
    """ReadOnlyQueryError when `query` gives `query_table` or `query` anything but literals
    (a name built in an expression, such as 'exp' || 'eriences', would read an empty table)."""
    import json

    if not _MENTIONS_TAKER.search(query):  # a connection costs ~30 ms; most queries name none
        return
    with duckdb.connect(":memory:") as con:
        [(text,)] = con.execute("SELECT json_serialize_sql(?)", [query]).fetchall()
    tree = json.loads(text)
    if tree.get("error"):  # not a plain SELECT (EXPLAIN, PRAGMA): they name their tables
        return
    for call in _table_calls(tree):
        name = call.get("function_name", "").lower()
        if name not in _NAME_TAKERS:
            continue
        for arg in call.get("arguments") or []:
            values = _literals(arg.get("expression") or {})
            if values is None or (name == "query" and depth >= 4):
                raise ReadOnlyQueryError(
                    f"vlmvac sql: {name}() takes only literal strings here (the tables a query "
                    f"reads are the ones it names), e.g. {_NAME_TAKERS[name]}, not a value "
                    "built in an expression"
                )
            for inner in values if name == "query" else []:
                if isinstance(inner, str):
                    check_literal_tables(inner, depth + 1)


def check_readonly(query: str) -> str:
    """The single read-only statement in `query`, as it will run; ReadOnlyQueryError otherwise.

    Decided by DuckDB's own parser: the statement's type must be a read (SELECT, which includes
    DESCRIBE, SHOW, SUMMARIZE and FROM-first queries; EXPLAIN of one; a listing PRAGMA). PIVOT
    parses as a multi-statement, so it runs as the subquery of a SELECT, which only a query can be.
    """
    statements = duckdb.extract_statements(query)
    if len(statements) != 1:
        raise ReadOnlyQueryError(f"vlmvac sql runs exactly one statement, got {len(statements)}")
    stmt = statements[0]
    kind = stmt.type
    if kind == _ST.SELECT:
        check_literal_tables(stmt.query)
        return stmt.query
    if kind == _ST.MULTI:
        wrapped = f"SELECT * FROM (\n{stmt.query}\n)"
        try:
            inner = duckdb.extract_statements(wrapped)
        except duckdb.ParserException:
            inner = []
        if len(inner) == 1 and inner[0].type in (_ST.SELECT, _ST.MULTI):
            check_literal_tables(wrapped)
            return wrapped
        raise ReadOnlyQueryError("vlmvac sql is read-only: this multi-part statement is refused")
    if kind == _ST.EXPLAIN:
        inner = duckdb.extract_statements(_inner_of_explain(stmt.query))
        if len(inner) != 1 or inner[0].type != _ST.SELECT:
            raise ReadOnlyQueryError("vlmvac sql is read-only: EXPLAIN only of a SELECT")
        check_literal_tables(inner[0].query)
        return stmt.query
    if kind == _ST.PRAGMA:
        m = re.match(r"\s*PRAGMA\s+(\w+)", stmt.query, re.IGNORECASE)
        if not m or m.group(1).lower() not in _READ_PRAGMAS:
            raise ReadOnlyQueryError(
                f"vlmvac sql is read-only: only PRAGMA {', '.join(sorted(_READ_PRAGMAS))}"
            )
        return stmt.query
    raise ReadOnlyQueryError(
        f"vlmvac sql is read-only: {kind.name} statements are refused "
        "(use SELECT, WITH ... SELECT, PIVOT, EXPLAIN, DESCRIBE, SHOW or PRAGMA table_info)"
    )


class _Stopper:
    """Interrupts a connection on Ctrl-C (when used on the main thread) or after `timeout_s`.

    The connection runs with external access disabled, which also turns off DuckDB's own check for
    Python signals; so SIGINT reaches a watcher thread through a wakeup fd, and the watcher calls
    `con.interrupt()`, again every 50 ms until the query returns (an interrupt that lands before
    the query starts would otherwise be lost).
    """

    def __init__(self, con: duckdb.DuckDBPyConnection, timeout_s: float | None) -> None:
        self.con = con
        self.timeout_s = timeout_s
        self.reason = ""
        self._done = threading.Event()
        self._sockets: tuple[socket.socket, socket.socket] | None = None
        self._old_fd = -1
        self._old_handler: object = None

    def __enter__(self) -> _Stopper:
        if threading.current_thread() is threading.main_thread():
            r, w = socket.socketpair()
            r.setblocking(False)
            w.setblocking(False)
            self._sockets = (r, w)
            self._old_fd = signal.set_wakeup_fd(w.fileno())
            self._old_handler = signal.signal(signal.SIGINT, self._on_sigint)
        self._thread = threading.Thread(target=self._watch, name="vlmvac-sql-stopper", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._sockets is not None:
            old = self._old_handler if self._old_handler is not None else signal.SIG_DFL
            signal.signal(signal.SIGINT, old)  # type: ignore[arg-type]
            signal.set_wakeup_fd(self._old_fd)
        self._done.set()
        if self._sockets is not None:
            with contextlib.suppress(OSError):
                self._sockets[1].send(b"\0")  # wake the watcher
        self._thread.join()
        if self._sockets is not None:
            for s in self._sockets:
                s.close()

    def _on_sigint(self, signum: int, frame: object) -> None:
        self.reason = self.reason or "interrupted (Ctrl-C)"

    def _watch(self) -> None:
        deadline = time.monotonic() + self.timeout_s if self.timeout_s else None
        while not self._done.is_set():
            if deadline is not None and time.monotonic() >= deadline and not self.reason:
                self.reason = f"timed out after {self.timeout_s:g} s (see --timeout)"
            if self.reason:
                self.con.interrupt()
                wait: float | None = 0.05
            else:
                wait = None if deadline is None else max(0.0, deadline - time.monotonic())
            if self._sockets is None:
                self._done.wait(wait)
                continue
            ready, _, _ = select.select([self._sockets[0]], [], [], wait)
            if ready:
                try:
                    data = self._sockets[0].recv(64)
                except OSError:
                    data = b""
                if int(signal.SIGINT) in data and not self._done.is_set():
                    self.reason = self.reason or "interrupted (Ctrl-C)"


def query_readonly(
    root: str | os.PathLike | RemotePath,
    sql: str,
    limit: int | None = DEFAULT_LIMIT,
    timeout_s: float | None = DEFAULT_TIMEOUT_S,
    memory_limit: str = DEFAULT_MEMORY_LIMIT,
) -> QueryResult:
    """Run ONE read-only statement against the pool tables: at most `limit` rows (None: all).

    Uses a throwaway in-memory DuckDB (so the catalog file is never locked) with a view per
    table: real ones for the tables the query names, typed empty ones for the rest, so only the
    named tables' files are listed. Local files are read by DuckDB with file access limited to
    the pool directory; object storage is read through Arrow datasets over pyarrow's native
    client, with DuckDB's own file access off (no DuckDB extension either way). `memory_limit`
    and the configuration are locked. DuckDB's spill files go to a private folder of the system
    temp dir, made for the query and removed after it (DuckDB's own default, `.tmp` of the current
    directory, is readable by any query, whatever `allowed_directories` says). Ctrl-C or `timeout_s` stop it with QueryStopped; a damaged
    partition file it reads raises DamagedPartitionError naming the file.
    """
    query = check_readonly(sql)
    if limit is not None and limit < 1:
        raise ValueError(f"limit must be >= 1 (or None for no cap), got {limit}")
    root = location(root)
    remote = isinstance(root, RemotePath)
    if remote:
        from . import remote as arrow  # pyarrow.dataset and its S3 client: object storage only

        root = arrow.check_remote(root)
    else:
        root = check_storage(root)
    scratch = tempfile.mkdtemp(prefix="vlmvac-sql-")
    con = duckdb.connect(":memory:")
    damaged: dict[str, DamagedPartitionError] = {}
    datasets: dict = {}
    try:
        with _Stopper(con, timeout_s) as stopper:
            try:
                if not remote:
                    pool_dir = sql_path(root / "pool") + os.sep
                    con.execute(f"SET allowed_directories=[{sql_literal(pool_dir)}]")
                con.execute(f"SET memory_limit={sql_literal(memory_limit)}")
                con.execute(f"SET temp_directory={sql_literal(scratch)}")
                con.execute("SET autoinstall_known_extensions=false")
                con.execute("SET autoload_known_extensions=false")
                con.execute("SET enable_external_access=false")
                if remote:
                    named = tables_in(query)
                    for name in TABLES:
                        if name not in named:
                            con.execute(f'CREATE TEMP VIEW "{name}" AS {empty_select(name)}')
                    datasets = arrow.create_remote_views(con, root, named)
                else:
                    damaged = create_views(con, root, temp=True, only_in=query, others_empty=True)
                con.execute("SET lock_configuration=true")
                cur = con.execute(query)
                rows = cur.fetchall() if limit is None else cur.fetchmany(limit + 1)
                columns = [d[0] for d in cur.description or []]
            except duckdb.Error as e:
                if stopper.reason:
                    raise QueryStopped(f"query stopped: {stopper.reason}") from None
                known = damage_named(e, damaged.values())
                if remote:
                    known = arrow.remote_damage(root, e, datasets)
                err = known or (None if remote else damage_of(root, e, tables_in(query)))
                if err is not None:
                    raise err from None
                raise
    finally:
        con.close()
        shutil.rmtree(scratch, ignore_errors=True)
    if limit is not None and len(rows) > limit:
        return QueryResult(columns, rows[:limit], True)
    return QueryResult(columns, rows, False)
