"""Issue 32's fresh round, its command lines: other values and replies than tests/faults/test_faults_*.py
use, run as one batch; and tables that fit a terminal.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from fault_cases.batch import batch_case
from fault_cases.common import ROOT, Cases, expect
from fixtures.faults import bad_argv

from vlmvac.pool import Pool

# ---------------------------------------------------------------- issue 32: a fresh round
# Other values and replies than tests/faults/test_faults_*.py use: the fixes, not the tests, again.

KEY = "bench-key-Wq4Lp7Xz9Rm2"  # no sk- prefix: masked because it is the key, not its shape


def _round3_paths(root: Path) -> dict[str, str]:
    names = ("foreign", "reproduce", "empty")
    return {n.upper(): str(root / n) for n in names}


def _make_round3_storage(root: Path) -> None:
    """A storage whose frames day 1 is a Parquet file of another schema, one whose only runs are
    in reproduce/ and one with an empty pool/ folder."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from pool_rows import sample_rows
    from report_pool import make_report_pool

    st = _round3_paths(root)
    pool = Pool(st["FOREIGN"])
    for d in (1, 2):
        pool.write_day("frames", "naive-s0", d, sample_rows("frames", 3, d, "naive-s0"))
    bad = Path(st["FOREIGN"]) / FOREIGN_PART
    pq.write_table(pa.table({"frame": ["x"], "score": [0.5], "when": [3]}), bad)
    make_report_pool(Path(st["REPRODUCE"]) / "reproduce")
    (Path(st["EMPTY"]) / "pool").mkdir(parents=True)


FOREIGN_PART = "pool/frames/robot_id=robot-0/run_id=naive-s0/day=1/part-0.parquet"

# (argv, a word the one line must hold): bounds and names with values the tests do not use.
ROUND3_BAD: list[tuple[list[str], str]] = [
    (["backfill", "--teacher-timeout-s", "1e-400"], "--teacher-timeout-s"),  # underflows to 0
    (["backfill", "--gate-threshold", "NaN"], "--gate-threshold"),
    (["backfill", "--energy-idle-s", "+Infinity"], "--energy-idle-s"),
    (["backfill", "--query-timeout-s", "-0.001"], "--query-timeout-s"),
    (["backfill", "--teacher-error-scale", "3.0000001"], "--teacher-error-scale"),
    (["backfill", "--teacher-concurrency", "0x10"], "--teacher-concurrency"),
    (["backfill", "--buffer-size", "-0"], "--buffer-size"),
    (["backfill", "--days", "1e3"], "--days"),
    (["backfill", "--days", "10001"], "--days"),
    (["backfill", "--seeds", "3,inf"], "--seeds"),
    (["backfill", "--seeds", "1e308"], "--seeds"),
    (["backfill", "--max-train-seconds", "1e309"], "--max-train-seconds"),
    (["backfill", "--teacher-breaker", "2.5"], "--teacher-breaker"),
    (["fleet", "--robots", "1001"], "--robots"),
    (["sql", "SELECT 1", "--timeout", "1e309"], "--timeout"),
    (["sql", "SELECT 1", "--timeout", "86400.5"], "--timeout"),
    (["sql", "SELECT 1", "--limit", "1e3"], "--limit"),
    (["cluster-eval", "--clusters", "-2"], "--clusters"),
    (["predict", "IMG", "--run", "nope-s0", "--day", "1", "--threshold", "-0.5"], "--threshold"),
    (["predict", "IMG", "--run", "nope-s0", "--day", "1", "--threshold", "1e308"], "--threshold"),
    (["serve", "--name", "x>y"], "--name"),
    (["serve", "--name", "night&day"], "--name"),
    (["serve", "--name", "tab\there"], "--name"),
    (["serve", "--name", "   "], "--name"),
    (["deploy", "--pool", ""], "--pool"),
    (["deploy", "--pool", "p%41"], "--pool"),
    (["deploy", "--pool", "a<b"], "--pool"),
    (["backfill", "--grounder-box-format", "0-100"], "--grounder-box-format"),
]

# Keys in the base URL (its userinfo, query or fragment): refused up front, never shown.
ROUND3_URLS = [
    ("http://bench-user-only-Kx81@localhost:8000/v1", "bench-user-only-Kx81"),
    ("https://alice:p4ss-Wq4Lp7@api.example.com/v1", "p4ss-Wq4Lp7"),
    ("http://%62ench-enc-Mm42@127.0.0.1:9/v1", "ench-enc-Mm42"),
    ("http://x:bench-colon-Tt55@[::1]:9/v1", "bench-colon-Tt55"),
    ("http://127.0.0.1:9/openai/v1?api-key=bench-query-Pp31", "bench-query-Pp31"),
    ("https://gw.example.com/v1?deployment=a&token=bench-tok-Qq62", "bench-tok-Qq62"),
    ("http://localhost:8000/v1#bench-frag-Rr73", "bench-frag-Rr73"),
]


def _round3_jobs(root: Path) -> list[dict]:
    jobs = []
    for i, (argv, says) in enumerate(ROUND3_BAD):
        tmp = root / f"bad-{i}"
        tmp.mkdir()
        jobs.append(
            {
                "name": "cli " + " ".join(argv),
                "argv": bad_argv(argv, tmp),
                "want": 2,
                "says": says,
                "forbid": [
                    "flows.backfill:backfill",
                    "flows.cli:cmd_serve",
                    "flows.cli:cmd_deploy",
                ],
            }
        )
    for i, (url, secret) in enumerate(ROUND3_URLS):
        store = root / f"url-{i}" / "store"
        argv = ["day", "--day", "1", "--teacher", "openai", "--teacher-base-url", url]
        jobs.append(
            {
                "name": f"key in the base URL: {url.split('//')[0]}//...{url[-14:-8]}",
                "argv": [*argv, "--storage", str(store)],
                "want": 2,
                "says": "--teacher-base-url",
                "hides": [secret],
                "forbid": ["flows.cli:cmd_day"],
            }
        )
    st = _round3_paths(root)
    for sql in (
        "SELECT count(*) FROM query_table(replace('framesX', 'X', ''))",
        "SELECT count(*) FROM query_table(printf('%s', 'frames'))",
        "SELECT count(*) FROM query_table(['frames', 'fra' || 'mes'])",
        "SELECT count(*) FROM query('SELECT * FROM query_table(upper(''frames''))')",
    ):
        jobs.append(
            {
                "name": f"sql refuses a built table name: {sql[21:60]}",
                "argv": ["sql", sql, "--storage", st["FOREIGN"]],
                "want": 2,
                "says": "literal strings",
            }
        )
    for sql in (
        "SELECT day, count(*) FROM frames GROUP BY day",
        "SELECT max(frame_id) FROM frames",
        "SELECT count(*) FROM query_table('frames')",
    ):
        jobs.append(
            {
                "name": f"sql over a partition of another schema: {sql[:30]}",
                "argv": ["sql", sql, "--storage", st["FOREIGN"]],
                "want": 1,
                "says": FOREIGN_PART,
            }
        )
    jobs.append(
        {
            "name": "report on a storage whose runs are in reproduce/",
            "argv": ["report", "--no-plots", "--storage", st["REPRODUCE"]],
            "want": 0,
            "says": str(Path(st["REPRODUCE"]) / "reproduce"),
        }
    )
    jobs.append(
        {
            "name": "report on an empty pool/ exits 1",
            "argv": ["report", "--no-plots", "--storage", st["EMPTY"]],
            "want": 1,
            "says": "no daily_metrics",
        }
    )
    return jobs


def issue32_command_lines(tmp_root: Path) -> Cases:
    """Issue 32's bad values, names, keys in URLs, built table names, foreign partitions and
    report folders, other values than the tests': one subprocess for them all."""
    root = tmp_root / "round3-root"
    root.mkdir()
    jobs = _round3_jobs(root)
    return [
        (
            job["name"],
            batch_case(root, jobs, i, _make_round3_storage),
            60 + 20 * len(jobs) if i == 0 else 60,
        )
        for i, job in enumerate(jobs)
    ]


def _on_a_terminal(argv: list[str], tmp: Path, columns: int) -> str:
    """What `vlmvac ARGV` prints on a pseudo-terminal `columns` wide (exit 0 wanted)."""
    import fcntl
    import pty
    import select
    import struct
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, columns, 0, 0))
    e = {k: v for k, v in os.environ.items() if k not in ("PREFECT_API_URL", "OPENAI_API_KEY")}
    e.update(PREFECT_HOME=str(tmp / "prefect"), PYTHONPATH=str(ROOT), COLUMNS=str(columns))
    cmd = [sys.executable, "-m", "vlmvac_flows.cli", *argv]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=e, stdin=slave, stdout=slave, stderr=slave)
    os.close(slave)
    out, t0 = b"", time.monotonic()
    while time.monotonic() - t0 < 120:
        if select.select([master], [], [], 1)[0]:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # the other side closed
                break
            if not chunk:
                break
            out += chunk
        elif proc.poll() is not None:
            break
    if proc.poll() is None:
        proc.kill()
    os.close(master)
    text = out.decode(errors="replace")
    expect(proc.wait() == 0, f"exit {proc.returncode}: {text[-300:]}")
    expect("Traceback" not in text, text[-300:], "traceback")
    return text


def tables_fit(argv: list[str], columns: int) -> Callable[[Path], None]:
    """`vlmvac ARGV` on a terminal `columns` wide: no table line wider, no value cut (no
    ellipsis). Prose lines (Table I's caption) are printed whole, for the terminal to wrap."""
    import re

    def case(tmp: Path) -> None:
        from report_pool import make_report_pool

        store = make_report_pool(tmp / "store")
        text = _on_a_terminal([*argv, "--storage", str(store)], tmp, columns)
        text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", text)  # colours take no column
        lines = [line.rstrip("\r") for line in text.splitlines()]
        table = [line for line in lines if set(line) & set("│┃━─┏┗└┡")]
        expect(bool(table), f"no table drawn: {text[-300:]}")
        wide = max(len(line) for line in table)
        expect(wide <= columns, f"a table line of {wide} columns on a terminal of {columns}")
        expect("\u2026" not in text, f"a cut value: {text[-300:]}")

    return case
