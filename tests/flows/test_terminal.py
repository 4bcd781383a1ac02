"""The terminal: Prefect's state lines off unless -v, rich tables only on a terminal; the typed
flow parameter."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from report_pool import make_report_pool

ROOT = Path(__file__).resolve().parents[2]
TINY = ["--frames-per-day", "6", "--image-size", "64", "--epochs", "1", "--threads", "1"]
TINY += [
    "--embedder",
    "tfidf",
    "--holdout-frames",
    "0",
    "--energy-idle-s",
    "0",
    "--base",
    "scratch",
]


def _day(storage: Path, server: str, *flags: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_LOGGING")}
    env["PREFECT_API_URL"] = f"{server}/api"  # the session's server: no temporary one a run
    cmd = [sys.executable, "-m", "flows.cli", "day", "--day", "1", *TINY, *flags]
    return subprocess.run(
        [*cmd, "--storage", str(storage)], cwd=ROOT, env=env, capture_output=True, text=True
    )


@pytest.mark.slow
def test_prefect_state_lines_only_with_verbose(prefect_server, tmp_path):
    quiet = _day(tmp_path / "a", prefect_server)
    assert quiet.returncode == 0, quiet.stderr[-2000:]
    assert "'f1'" in quiet.stdout
    assert "Task run" not in quiet.stderr and "Finished in state" not in quiet.stderr
    assert "student fit" not in quiet.stderr  # no progress bars when piped
    loud = _day(tmp_path / "b", prefect_server, "-v")
    assert loud.returncode == 0, loud.stderr[-2000:]
    assert "Finished in state Completed" in loud.stderr


@pytest.mark.slow
def test_a_first_day_builds_its_base_before_the_day_starts(prefect_server, tmp_path):
    base = ["--base", "pretrained", "--pretrain-frames", "24", "--pretrain-epochs", "1"]
    ran = _day(tmp_path / "s", prefect_server, *base)
    assert ran.returncode == 0, ran.stderr[-2000:]
    # announced on stderr by the command, not from inside the day's flow on stdout
    assert "pretraining the builtin student's base" in ran.stderr
    assert "pretraining" not in ran.stdout and "'f1'" in ran.stdout
    assert len(list((tmp_path / "s" / "base").glob("base-*.pt"))) == 1


@pytest.mark.slow
def test_sql_and_report_are_rich_tables_on_a_terminal_and_plain_when_piped(
    tmp_path, capsys, monkeypatch
):
    from flows import terminal
    from flows.cli import main

    root = make_report_pool(tmp_path / "pool")
    query = ["sql", "SELECT method, day, f1 FROM daily_metrics ORDER BY 1, 2", "--storage"]
    assert main([*query, str(root)]) == 0
    plain = capsys.readouterr().out
    assert plain.splitlines()[0].split() == ["method", "day", "f1"] and "┃" not in plain
    monkeypatch.setenv("COLUMNS", "240")
    monkeypatch.setattr(terminal, "rich_wanted", lambda fmt: fmt == "table")
    monkeypatch.setattr("flows.commands_pool.rich_wanted", terminal.rich_wanted)
    assert main([*query, str(root)]) == 0
    assert "┃ method ┃" in capsys.readouterr().out.replace("  ", " ")
    assert main([*query, str(root), "--format", "csv"]) == 0
    assert capsys.readouterr().out.startswith("method,day,f1\n")
    assert main(["report", "--storage", str(root), "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert "Table I" in out and "┃" in out and "replay" in out


def test_the_config_parameter_is_a_form_that_refuses_unknown_keys_and_bad_values():
    from pydantic import ValidationError

    from flows.backfill import backfill
    from flows.day import day_flow
    from flows.params import RunConfigModel

    schema = RunConfigModel.model_json_schema()
    assert schema["additionalProperties"] is False
    gate = schema["properties"]["gate_threshold"]
    assert gate["maximum"] == 1.0 and "teacher" in gate["description"]
    assert schema["properties"]["base"]["enum"] == ["pretrained", "scratch"]
    for bad in ({"nope": 1}, {"epochs": -1}, {"method": "nope"}, {"base": "x"}):
        with pytest.raises(ValidationError):
            RunConfigModel(**bad)
    for f in (day_flow, backfill):
        props = f.parameters.model_dump()["properties"]
        assert (
            props["config"].get("$ref", "").endswith("RunConfigModel") or "allOf" in props["config"]
        )


def test_the_terminal_bars_hear_each_day_from_the_progress(capsys):
    from flows.terminal import fleet_progress, runs_progress

    with runs_progress(2, enabled=True) as progress:
        assert progress.bars  # each day draws its epochs and teacher queries too
        progress.day_done("replay-s0", 1, {"f1": 0.25})
        progress.day_done("replay-s0", 2, None)
    err = capsys.readouterr().err
    assert "run-days" in err and "replay-s0 day 1 F1 0.250" in err and "2/2" in err
    robots = {"replay-s0": "robot-0", "robot-1-replay-s0": "robot-1"}
    with fleet_progress(robots, 1, enabled=True) as progress:
        assert not progress.bars  # a fleet's days draw no bars of their own
        progress.day_done("robot-1-replay-s0", 1, None)
    err = capsys.readouterr().err
    assert "robot-1" in err and "robot-1-replay-s0 day 1 (done before)" in err
    with runs_progress(2, enabled=False) as progress:
        assert not progress.bars
        progress.day_done("replay-s0", 1, {"f1": 0.25})  # nobody listens: nothing is drawn
    assert capsys.readouterr().err == ""


def _on_a_terminal(cmd: list[str], timeout_s: float = 300) -> str:
    """What `cmd` draws on a pseudo-terminal (stdout and stderr together), as a user sees it."""
    import fcntl
    import pty
    import select
    import struct
    import termios
    import time

    master, slave = pty.openpty()
    # a terminal of 40 x 160 (a fresh pty is 0 x 0, where tqdm draws nothing)
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 160, 0, 0))
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_LOGGING")}
    proc = subprocess.Popen(
        cmd, cwd=ROOT, env={**env, "COLUMNS": "160"}, stdin=slave, stdout=slave, stderr=slave
    )
    os.close(slave)
    out, t0 = b"", time.monotonic()
    while time.monotonic() - t0 < timeout_s:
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
    proc.kill() if proc.poll() is None else None
    os.close(master)
    assert proc.wait() == 0, out.decode(errors="replace")[-3000:]
    return out.decode(errors="replace")


@pytest.mark.slow
def test_the_first_run_shows_its_pretraining_and_no_library_bars(tmp_path):
    """A first backfill on a terminal says it is pretraining the base before its run-days bar
    starts, and the embedding model's own loading bars stay out of ours."""
    tiny = [a for a in TINY if a not in ("--base", "scratch", "--embedder", "tfidf")]
    cmd = [sys.executable, "-m", "flows.cli", "backfill", "--days", "1", "--methods", "replay"]
    cmd += [*tiny, "--pretrain-frames", "12", "--pretrain-epochs", "1", "--workers", "1"]
    out = _on_a_terminal([*cmd, "--no-plots", "--storage", str(tmp_path)])
    assert "pretraining the builtin student's base" in out
    assert out.index("pretraining the builtin student's base") < out.index("run-days")
    assert "Loading weights" not in out


@pytest.mark.parametrize("columns", [160, 120, 80])
def test_rich_tables_fit_the_terminal_and_never_cut_a_header_or_a_value(
    columns: int, tmp_path, capsys, monkeypatch
):
    from flows.terminal import header_words, print_rich_table
    from vlmvac.analysis import load, report

    root = make_report_pool(tmp_path / "pool")
    rows = load.load_metrics(root)
    monkeypatch.setenv("COLUMNS", str(columns))
    tables = [
        report.table_one_rows(load.build_table(root, rows)),
        (report.PER_DAY_HEADER, report.per_day_rows(rows)),
    ]
    stacked = []
    for header, body in tables:
        print_rich_table(header, body, "Table I")
        out = capsys.readouterr().out
        lines = out.splitlines()
        assert max(len(line) for line in lines) <= columns and "…" not in out, out
        cells = [c.strip() for line in lines for c in line.replace("┃", "│").split("│")]
        words = {w for c in cells for w in c.split()}
        for w in (w for h in header for w in h.split()):  # whole, or broken after its hyphen
            assert w in words or set(header_words(w)) <= words, (w, out)
        for r in body:
            assert {report._fmt(c) for c in r} <= set(cells), (r, out)  # every value whole
        stacked.append("Table I (continued)" in out)
    assert stacked == [columns < 160, columns < 120]  # Table I fits 160 columns, per day 120
