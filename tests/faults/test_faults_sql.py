"""vlmvac sql under attack (issues 11, 20): read-only by parsing, bounded by a row cap, a
memory limit, a timeout and Ctrl-C."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from fixtures.faults import REPO, RUNAWAY, snapshot

from flows.cli import main
from vlmvac.pool import (
    QueryStopped,
    ReadOnlyQueryError,
    format_result,
    query_readonly,
)

# ---------------------------------------------------------------- vlmvac sql: read-only by parsing


@pytest.mark.parametrize(
    ("sql", "want"),
    [
        ("SELECT 1 AS load", [(1,)]),
        ("SELECT $$COPY$$ AS attach", [("COPY",)]),
        ("SELECT 'INSTALL' AS export, 2 AS checkpoint", [("INSTALL", 2)]),
        ("PIVOT (SELECT 1 AS a, 2 AS b UNION ALL SELECT 3, 4) ON a USING sum(b)", [(2, 4)]),
        (
            "UNPIVOT (SELECT 1 AS a, 2 AS b) ON a, b INTO NAME k VALUE v ORDER BY k",
            [("a", 1), ("b", 2)],
        ),
        ("FROM range(2)", [(0,), (1,)]),
        ("SELECT count(*) FROM experiences WHERE item != 'load'", [(12,)]),
    ],
)
def test_sql_allows_every_read_whatever_its_words(storage: Path, sql: str, want: list) -> None:
    assert query_readonly(storage, sql)[1] == want


@pytest.mark.slow
@pytest.mark.parametrize(
    "sql",
    [
        "COPY (SELECT 1) TO 'pool/x.csv'",
        "COPY frames TO 'out.parquet'",
        "CREATE TABLE x AS PIVOT (SELECT 1 AS a, 2 AS b) ON a USING sum(b)",
        "CREATE TEMP TABLE x AS SELECT 1",
        "CREATE MACRO m() AS 1",
        "INSERT INTO frames SELECT * FROM frames",
        "UPDATE frames SET room = 'x'",
        "DELETE FROM frames",
        "DROP VIEW frames",
        "ALTER VIEW frames RENAME TO f",
        "ATTACH 'x.duckdb'",
        "DETACH memory",
        "INSTALL httpfs",
        "LOAD httpfs",
        "EXPORT DATABASE 'dump'",
        "IMPORT DATABASE 'dump'",
        "SET threads = 1",
        "RESET memory_limit",
        "USE memory",
        "CALL checkpoint()",
        "CHECKPOINT",
        "VACUUM",
        "BEGIN",
        "PREPARE p AS SELECT 1",
        "EXECUTE p",
        "PRAGMA enable_profiling",
        "EXPLAIN ANALYZE COPY frames TO 'x.csv'",
        "SELECT 1; COPY frames TO 'x.csv'",
        "WITH a AS (SELECT 1) INSERT INTO frames SELECT * FROM a",
    ],
)
def test_sql_refuses_every_write_and_escape(storage: Path, sql: str) -> None:
    before = snapshot(storage)
    with pytest.raises(ReadOnlyQueryError, match="vlmvac sql"):
        query_readonly(storage, sql)
    assert snapshot(storage) == before
    assert not list(storage.parent.glob("*.csv")) and not (storage / "pool" / "x.csv").exists()


@pytest.mark.parametrize(
    "sql",
    [
        "SELECT count(*) FROM query_table('exp' || 'eriences')",
        "WITH t AS (SELECT * FROM query_table(lower('FRAMES'))) SELECT count(*) FROM t",
        "SELECT count(*) FROM (SELECT 'frames' AS t), query_table(t)",
        "SELECT count(*) FROM query('FROM exp' || 'eriences')",
        "SELECT count(*) FROM query('FROM query_table(''exp'' || ''eriences'')')",
        "EXPLAIN SELECT * FROM QUERY_TABLE(concat('fra', 'mes'))",
    ],
)
def test_sql_refuses_table_names_built_in_an_expression(
    storage: Path, sql: str, capsys: pytest.CaptureFixture
) -> None:
    with pytest.raises(ReadOnlyQueryError, match=r"takes only literal strings.*built in an expr"):
        query_readonly(storage, sql)
    assert main(["sql", sql, "--storage", str(storage)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "literal strings" in err, err


def test_sql_takes_literal_table_names_in_table_functions(storage: Path) -> None:
    for sql in (
        "SELECT count(*) FROM query_table('experiences')",
        "SELECT count(*) FROM query_table(['experiences', 'experiences'])",
        "SELECT count(*) FROM query('SELECT * FROM experiences')",
    ):
        assert query_readonly(storage, sql)[1][0][0] in (12, 24), sql


def test_sql_row_cap_cuts_and_says_so(storage: Path, capsys: pytest.CaptureFixture) -> None:
    res = query_readonly(storage, "SELECT * FROM range(25)", limit=10)
    assert res.truncated and len(res.rows) == 10 and res.columns == ["range"]
    assert not query_readonly(storage, "SELECT * FROM range(10)", limit=10).truncated
    assert "row cap" in format_result(res.columns, res.rows, truncated=True).splitlines()[-1]
    assert main(["sql", "SELECT * FROM range(20000)", "--storage", str(storage)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2 + 10_000 + 1 and "10000 rows shown" in out[-1] and "row cap" in out[-1]
    args = ["sql", "SELECT * FROM range(50)", "--storage", str(storage), "--limit", "5"]
    assert main([*args, "--format", "csv"]) == 0
    cap = capsys.readouterr()
    assert cap.out.split() == ["range", "0", "1", "2", "3", "4"] and "row cap" in cap.err
    assert main([*args, "--limit", "0", "--format", "csv"]) == 0  # 0: no cap
    assert len(capsys.readouterr().out.split()) == 51


def test_sql_memory_limit_is_set(storage: Path) -> None:
    rows = query_readonly(storage, "SELECT current_setting('memory_limit')", memory_limit="100MB")
    assert rows[1][0][0].endswith("MiB") and float(rows[1][0][0].split()[0]) < 100


def test_sql_timeout_stops_a_runaway_query(storage: Path) -> None:
    box: dict[str, BaseException] = {}

    def run() -> None:
        try:
            query_readonly(storage, RUNAWAY, timeout_s=0.5)
        except BaseException as e:  # noqa: BLE001 - the test inspects whatever came out
            box["error"] = e

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(timeout=120)
    assert not t.is_alive(), "the timeout did not stop the query"
    assert isinstance(box.get("error"), QueryStopped) and "timed out" in str(box["error"])


@pytest.mark.slow
def test_sql_ctrl_c_stops_a_runaway_query(storage: Path) -> None:
    # the child ignores SIGINT until the query installs its own handler, so a signal sent early
    # is lost rather than killing the interpreter; the loop keeps sending. The child sets that
    # itself: a preexec_fn would run Python in a fork of pytest, where Prefect's at-fork handler
    # segfaults once earlier tests have started its threads.
    script = (
        "import signal, sys\n"
        "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
        "print('ready', flush=True)\n"
        "from flows.cli import main\n"
        f"sys.exit(main(['sql', {RUNAWAY!r}, '--storage', {str(storage)!r}, '--timeout', '0']))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-c", script],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        assert proc.stdout.readline() == b"ready\n"  # SIGINT is ignored from here on
        for _ in range(240):  # at most about 2 minutes
            if proc.poll() is not None:
                break
            proc.send_signal(signal.SIGINT)
            time.sleep(0.5)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, (out, err)
    assert b"interrupted (Ctrl-C)" in err and b"Traceback" not in err


def test_sql_reads_no_file_of_duckdbs_default_temp_dir(
    storage: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import duckdb

    work = tmp_path / "work"
    (work / ".tmp").mkdir(parents=True)
    (work / ".tmp" / "secret.csv").write_text("a,b\n1,2\n")
    monkeypatch.chdir(work)  # DuckDB's default temp_directory is .tmp of the current directory
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr("tempfile.tempdir", str(scratch))
    for path in (".tmp/secret.csv", str(work / ".tmp" / "secret.csv")):
        with pytest.raises(duckdb.PermissionException, match="disabled by configuration"):
            query_readonly(storage, f"SELECT * FROM read_csv('{path}')")
    [(temp,)] = query_readonly(storage, "SELECT current_setting('temp_directory')").rows
    assert Path(temp).parent == scratch and not list(scratch.iterdir())  # its own, then removed
    # and a query larger than the memory limit still spills there
    big = "SELECT count(DISTINCT (i * 7919) % 2000003) FROM range(3000000) t(i)"
    assert query_readonly(storage, big, memory_limit="30MB").rows == [(2000003,)]
