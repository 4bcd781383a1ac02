"""The command line under signals (issue 11): a killed backfill reaps its temporary Prefect
server, a server late to start is one line, and Prefect's logs keep a clear error without its
traceback."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fixtures.faults import REPO

from flows.cli import main

# ---------------------------------------------------------------- a killed backfill


def _children(pid: int) -> list[tuple[int, str]]:
    """(pid, command line) of the processes whose parent is `pid`."""
    out = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            stat = (proc / "stat").read_text()
            cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            out.append((int(proc.name), cmd))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_killing_a_backfill_reaps_its_temporary_prefect_server(
    tmp_path: Path, fresh_prefect_home: Path, sig
) -> None:
    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    env.update(PREFECT_HOME=str(fresh_prefect_home), PYTHONPATH=str(REPO))
    argv = [sys.executable, "-m", "flows.cli", "backfill", "--methods", "naive", "--days", "3"]
    argv += ["--storage", str(tmp_path / "store"), "--base", "scratch", "--epochs", "1"]
    proc = subprocess.Popen(
        argv, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        server = []
        for _ in range(1200):  # the temporary server takes 5-60 s to start on a busy machine
            server = [p for p, cmd in _children(proc.pid) if "uvicorn" in cmd and "prefect" in cmd]
            if server or proc.poll() is not None:
                break
            time.sleep(0.1)
        assert server, "no temporary Prefect server appeared"
        proc.send_signal(sig)
        proc.wait(timeout=60)
        for _ in range(300):
            if not _alive(server[0]):
                break
            time.sleep(0.1)
        assert not _alive(server[0]), "the temporary Prefect server outlived its backfill"
    finally:
        if proc.poll() is None:
            proc.kill()


def _late_server_said(err: str, wait: str) -> None:
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert f"did not answer within {wait} s" in err and "prefect server start" in err, err
    assert "PREFECT_API_URL" in err and "PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS" in err


def test_a_temporary_server_late_to_start_is_one_line_naming_the_ways_out(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    import flows.cli

    def late(args):
        raise RuntimeError(
            "Timed out while attempting to connect to ephemeral Prefect API server. Ephemeral "
            "server process exited with code 1. stdout: \nstderr: sqlite3.OperationalError: ..."
        )

    monkeypatch.setattr(flows.cli, "cmd_backfill", late)
    assert main(["backfill", "--storage", str(tmp_path / "store")]) == 1
    err = capsys.readouterr().err.strip()
    _late_server_said(err, os.environ["PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS"])
    assert "exited with code 1" in err and "sqlite3" not in err


@pytest.mark.slow
def test_a_temporary_server_that_does_not_start_in_time_is_one_line_and_exit_1(
    tmp_path: Path,
) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_API")}
    env["PREFECT_HOME"] = str(tmp_path / "prefect")
    env["PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS"] = "1"  # it takes seconds to start
    cmd = [sys.executable, "-m", "flows.cli", "day", "--day", "1", "--base", "scratch"]
    cmd += ["--frames-per-day", "2", "--storage", str(tmp_path / "store")]
    done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 1, done.stderr[-3000:]
    _late_server_said(done.stderr.strip(), "1")
    env.pop("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS")
    probe = (
        "import flows, os; print(os.environ['PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS'])"
    )
    waits = subprocess.run([sys.executable, "-c", probe], cwd=REPO, env=env, capture_output=True)
    assert int(waits.stdout) >= 300  # unset: a patient wait, not Prefect's 20 s


def test_prefect_logs_keep_a_clear_errors_message_without_its_traceback() -> None:
    import logging

    from flows.errors import no_traceback as _no_traceback
    from vlmvac.teacher import TeacherUnavailable

    for exc, kept in (
        (TeacherUnavailable("the teacher failed on 6 of 6"), False),
        (OSError(), True),
    ):
        try:
            raise exc
        except Exception:
            record = logging.LogRecord("prefect.task_runs", 40, "", 0, "failed", (), sys.exc_info())
        assert _no_traceback(record) and (record.exc_info is not None) == kept
