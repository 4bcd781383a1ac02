"""The command line under bad input and signals (issues 11, 20): one line and exit 2 before
Prefect starts, clear errors without tracebacks, escaped output, a killed backfill reaped."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fixtures.faults import BAD_COMMAND_LINES, REPO, bad_argv, first_partition, truncate

from flows.cli import build_parser, main

# ---------------------------------------------------------------- the CLI: one line, exit 2


@pytest.mark.slow
@pytest.mark.parametrize(
    ("argv", "says"), BAD_COMMAND_LINES, ids=[" ".join(a) for a, _ in BAD_COMMAND_LINES]
)
def test_every_bad_value_is_one_line_naming_it_and_exit_2(
    argv: list[str], says: str, tmp_path: Path, capsys, monkeypatch
) -> None:
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    argv = bad_argv(argv, tmp_path)
    says = bad_argv([says], tmp_path)[0]
    with pytest.raises(SystemExit) as e:
        code = main(argv)
        raise SystemExit(code)
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert says in err, err
    assert not (tmp_path / "store" / "pool").exists()  # refused before anything was written


@pytest.mark.parametrize("userinfo", ["me:sk-url-Zq8v3NnW1rTy", "sk-url-Zq8v3NnW1rTy", ":pw"])
def test_a_key_in_the_base_url_is_refused_without_showing_it(
    userinfo: str, tmp_path: Path, capsys, monkeypatch
) -> None:
    import flows.backfill

    def never(*a, **k):
        raise AssertionError("the backfill flow started")

    monkeypatch.setattr(flows.backfill, "backfill", never)
    url = f"http://{userinfo}@127.0.0.1:9/v1"
    argv = ["backfill", "--teacher", "openai", "--teacher-base-url", url]
    with pytest.raises(SystemExit) as e:
        main([*argv, "--storage", str(tmp_path / "store")])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1, err
    assert "--teacher-base-url" in err and "OPENAI_API_KEY" in err and "***@127.0.0.1" in err
    assert userinfo.lstrip(":") not in err and "Zq8v3" not in err
    assert not (tmp_path / "store").exists()


# ---------------------------------------------------------------- numbers and names (issue 32)

# The least each command needs besides the option under test.
_BASE = {
    "fleet": ["--robots", "1"],
    "day": ["--day", "1"],
    "predict": ["x.png", "--run", "r", "--day", "1"],
    "export": ["out", "--run", "r", "--day", "1"],
    "sql": ["SELECT 1"],
    "deploy": ["--pool", "p"],
}
# Option types that convert text to something other than a number.
_NOT_NUMBERS = {"str", "Path", "csv_list", "memory_size", "method_list", "not_a_file"}
_NOT_NUMBERS |= {"pool_url", "storage_root", "prefect_name", "feature_list", "weights_file"}


def _numeric_options() -> list[tuple[str, str, object, object]]:
    """(command, option, its Number, its action) for every numeric option of every subcommand."""
    from flows.argtypes import Numbers

    sub = next(a for a in _PARSER._actions if a.dest == "command")
    out = []
    for command, p in sub.choices.items():
        for a in p._actions:
            if a.type is None or getattr(a.type, "__name__", "") in _NOT_NUMBERS:
                continue
            number = a.type.number if isinstance(a.type, Numbers) else a.type
            out.append((command, a.option_strings[-1], number, a))
    return out


_PARSER = build_parser()  # parse_args leaves it as it is: one for every case
NUMERIC = _numeric_options()


def test_every_numeric_option_is_a_bounded_number_said_in_its_help() -> None:
    from flows.argtypes import Number

    options = {(c, o) for c, o, _, _ in NUMERIC}
    assert ("sql", "--timeout") in options and ("deploy", "--robots") in options
    assert ("cluster-eval", "--teacher-error-scale") in options and (
        "reproduce",
        "--seeds",
    ) in options
    for command, option, number, action in NUMERIC:
        assert isinstance(number, Number), (command, option, action.type)
        assert number.high < 2**63 and number.span in action.help, (command, option)
        default = action.default
        for d in default if isinstance(default, list) else [default]:
            assert d is None or number.low <= d <= number.high, (command, option)


@pytest.mark.parametrize(
    ("command", "option", "number"),
    [(c, o, n) for c, o, n, _ in NUMERIC],
    ids=[f"{c} {o}" for c, o, _, _ in NUMERIC],
)
def test_every_numeric_option_refuses_what_is_past_its_bounds(
    command: str, option: str, number, capsys
) -> None:
    refused = ["inf", "-inf", "nan", "1e308", "-1e308", f"{number.high}1", str(number.high + 1)]
    taken = [str(number.high)]
    for value in ("0", "-1"):
        low_ok = float(value) > number.low if number.above else float(value) >= number.low
        (taken if low_ok else refused).append(value)
    for value in refused:
        with pytest.raises(SystemExit) as e:
            _PARSER.parse_args([command, *_BASE.get(command, []), f"{option}={value}"])
        err = capsys.readouterr().err.strip()
        assert e.value.code == 2 and len(err.splitlines()) == 1, (value, err)
        assert f"argument {option}" in err, (value, err)
    for value in taken:
        _PARSER.parse_args([command, *_BASE.get(command, []), f"{option}={value}"])


def _refused_before_prefect(argv: list[str], capsys, monkeypatch, *says: str) -> str:
    """main(argv) exits 2 with one line holding each of `says`, no command started: the line."""
    import flows.cli

    def never(*a, **k):
        raise AssertionError("the command started")

    for name in ("cmd_backfill", "cmd_serve", "cmd_deploy", "cmd_day"):
        monkeypatch.setattr(flows.cli, name, never)
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert all(s in err for s in says), err
    return err


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["serve", "--name", ""], "empty"),
        (["serve", "--name", "a/b"], "/"),
        (["serve", "--name", "night\x1b[2J"], "control character"),
        (["serve", "--name", "a%20b"], "%"),
        (["deploy", "--pool", "a/b"], "/"),
        (["deploy", "--pool", " "], "empty"),
    ],
)
def test_a_deployment_or_pool_name_prefect_refuses_is_refused_first(
    argv: list[str], says: str, tmp_path: Path, capsys, monkeypatch
) -> None:
    option = "--name" if argv[0] == "serve" else "--pool"
    argv = [*argv, "--storage", str(tmp_path)]
    err = _refused_before_prefect(argv, capsys, monkeypatch, f"argument {option}", says)
    assert "\x1b" not in err


def test_a_prefect_name_takes_printable_names() -> None:
    from flows.argtypes import prefect_name

    assert prefect_name("vlmvac-nightly") == "vlmvac-nightly"
    assert prefect_name("robot café 2") == "robot café 2"


@pytest.mark.parametrize("device", ["cuda", "mps"])
def test_a_device_torch_does_not_see_is_refused_first(
    device: str, tmp_path: Path, capsys, monkeypatch
) -> None:
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    argv = ["backfill", "--student", "yolov8n", "--device", device, "--storage", str(tmp_path)]
    _refused_before_prefect(argv, capsys, monkeypatch, "argument --device")
    assert not (tmp_path / "pool").exists()


def test_a_device_torch_sees_is_taken(tmp_path: Path, monkeypatch) -> None:
    import torch

    from vlmvac.config import RunConfig
    from vlmvac.pipeline.backends import local_problems

    cfg = RunConfig(storage=tmp_path, student="yolov8n", device="cuda")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert local_problems(cfg) == []
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert local_problems(cfg)[0][0] == "device"


def test_owl_weights_not_here_are_refused_first(tmp_path: Path, capsys, monkeypatch) -> None:
    import huggingface_hub

    empty = tmp_path / "owl"
    empty.mkdir()
    for argv, option in (
        (["--grounder", "owlvit", "--grounder-model", str(tmp_path / "nope")], "--grounder-model"),
        (["--grounder", "owlv2", "--grounder-model", str(empty)], "--grounder-model"),
    ):
        argv = ["backfill", *argv, "--storage", str(tmp_path / "store")]
        _refused_before_prefect(argv, capsys, monkeypatch, f"argument {option}", "--grounder-model")
    # the default hub id, not in the cache
    monkeypatch.setattr(huggingface_hub, "try_to_load_from_cache", lambda *a, **k: None)
    argv = ["backfill", "--grounder", "owlvit", "--storage", str(tmp_path / "store")]
    _refused_before_prefect(argv, capsys, monkeypatch, "argument --grounder:", "google/owlvit")
    assert not (tmp_path / "store").exists()


def test_owl_weights_in_a_folder_or_the_cache_are_taken(tmp_path: Path, monkeypatch) -> None:
    import huggingface_hub

    from vlmvac.teacher.owlvit import weights_problem

    (tmp_path / "config.json").write_text("{}")
    assert weights_problem(str(tmp_path)) == ""
    cached = str(tmp_path / "config.json")
    monkeypatch.setattr(huggingface_hub, "try_to_load_from_cache", lambda *a, **k: cached)
    assert weights_problem("google/owlvit-base-patch32") == ""


@pytest.mark.parametrize(
    "extra", [["--teacher", "openai"], ["--embedder", "openai"]], ids=["teacher", "embedder"]
)
def test_a_non_ascii_api_key_is_refused_first_unshown(
    extra: list[str], tmp_path: Path, capsys, monkeypatch
) -> None:
    monkeypatch.setenv("OPENAI_API_KEY", "sk-\u201cZq8v3\u201d")
    argv = ["backfill", *extra, "--storage", str(tmp_path)]
    err = _refused_before_prefect(argv, capsys, monkeypatch, "OPENAI_API_KEY", "non-ASCII")
    assert "Zq8v3" not in err


def test_a_non_ascii_api_key_no_backend_sends_is_left_alone(tmp_path: Path, monkeypatch) -> None:
    from flows.options import checked_config

    monkeypatch.setenv("OPENAI_API_KEY", "sk-\u201cZq8v3\u201d")
    args = build_parser().parse_args(["backfill", "--storage", str(tmp_path)])
    checked_config(args)  # the simulated teacher and MiniLM never send it
    assert args.config.teacher == "simulated"


def test_serve_on_a_port_another_server_holds_is_refused_first(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    import socket

    monkeypatch.delenv("PREFECT_API_URL", raising=False)
    with socket.socket() as other:
        other.bind(("127.0.0.1", 0))
        other.listen()
        port = other.getsockname()[1]
        argv = ["serve", "--port", str(port), "--storage", str(tmp_path)]
        _refused_before_prefect(argv, capsys, monkeypatch, "argument --port", str(port))
    from flows.argtypes import port_taken

    assert port_taken(port) is None  # free again once the other server is gone


# ---------------------------------------------------------------- report


def test_report_on_read_only_storage_prints_the_tables(storage: Path) -> None:
    from vlmvac.analysis import report

    def no_writes(*a, **k):
        raise PermissionError(13, "Permission denied")

    with pytest.MonkeyPatch.context() as m:
        m.setattr(report, "plot", no_writes)
        text = report.render(storage)
    assert "plots not written" in text and "Permission denied" in text and "replay" in text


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


# ---------------------------------------------------------------- the pool and the storage (issue 20)


def test_a_damaged_partition_is_refused_before_prefect_and_report_says_it_in_one_line(
    storage: Path, capsys, monkeypatch
) -> None:
    import flows.backfill

    bad = first_partition(storage, "daily_metrics", "naive-s0", 2)
    truncate(bad)

    def never(*a, **k):
        raise AssertionError("the backfill flow started")

    monkeypatch.setattr(flows.backfill, "backfill", never)
    argv = ["backfill", "--methods", "naive", "--days", "2", "--storage", str(storage)]
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1, err
    assert "--storage" in err and str(bad) in err and "run naive-s0, day 2" in err
    assert main(["report", "--storage", str(storage), "--no-plots"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(bad) in err and "Traceback" not in err, err


def test_report_reads_the_one_folder_demo_or_reproduce_wrote_and_an_empty_one_exits_1(
    tmp_path: Path, capsys
) -> None:
    from report_pool import make_report_pool

    top = tmp_path / "store"
    make_report_pool(top / "demo")
    (top / "base").mkdir()  # the shared pretrained base: no runs
    assert main(["report", "--storage", str(top), "--no-plots"]) == 0
    cap = capsys.readouterr()
    assert "Table I" in cap.out and "replay" in cap.out, cap.out
    assert len(cap.err.strip().splitlines()) == 1 and str(top / "demo") in cap.err, cap.err
    assert "vlmvac demo --storage" in cap.err
    make_report_pool(top / "reproduce-large")
    page = tmp_path / "page.html"
    assert main(["report", "--storage", str(top), "--no-plots", "--html", str(page)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--storage" in err, err
    assert str(top / "demo") in err and str(top / "reproduce-large") in err and not page.exists()
    empty = tmp_path / "empty"
    (empty / "demo").mkdir(parents=True)
    assert main(["report", "--storage", str(empty), "--html", str(page)]) == 1
    cap = capsys.readouterr()
    assert cap.out == "" and len(cap.err.strip().splitlines()) == 1, cap
    assert "no daily_metrics" in cap.err and str(empty) in cap.err and not page.exists()


@pytest.mark.slow
@pytest.mark.parametrize(
    "argv",
    [
        ["report"],
        ["backfill"],
        ["day", "--day", "1"],
        ["predict", "x.png", "--run", "r", "--day", "1"],
        ["export", "out", "--run", "r", "--day", "1"],
        ["cluster-eval"],
    ],
)
def test_s3_storage_without_its_driver_is_one_line_for_every_command(
    argv: list[str], capsys, monkeypatch
) -> None:
    import importlib

    from vlmvac import storage as storage_mod

    monkeypatch.setitem(sys.modules, "s3fs", None)  # import s3fs raises ImportError
    monkeypatch.setattr(storage_mod, "_FILESYSTEMS", {})
    # fsspec keeps the s3fs class once an earlier test has loaded it
    known = importlib.import_module("fsspec.registry")._registry
    for protocol in ("s3", "s3a"):
        monkeypatch.delitem(known, protocol, raising=False)
    with pytest.raises(SystemExit) as e:
        main([*argv, "--storage", "s3://bucket/prefix"])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1, err
    assert "--storage" in err and "fsspec driver" in err and "fleet" in err


def test_a_full_disk_at_run_time_is_one_line_naming_the_storage(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    import flows.cli

    def full(args):
        try:
            raise OSError(28, "No space left on device")
        except OSError as e:
            raise RuntimeError("[enforce fail at inline_container.cc:672] unexpected pos") from e

    monkeypatch.setattr(flows.cli, "cmd_export", full)
    argv = ["export", str(tmp_path / "out"), "--run", "r", "--day", "1"]
    assert main([*argv, "--storage", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no space left" in err and str(tmp_path) in err, err


def test_a_usage_error_is_one_line_exit_2_in_any_command(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    import flows.cli
    from vlmvac.errors import UsageError

    def bad(args):
        raise UsageError("no such thing\x1b[31m")

    monkeypatch.setattr(flows.cli, "cmd_sql", bad)
    assert main(["sql", "SELECT 1", "--storage", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err == "vlmvac sql: no such thing\\x1b[31m\n", err


@pytest.mark.parametrize("command", ["predict", "export"])
def test_a_plain_value_error_in_predict_or_export_is_a_bug_not_a_usage_error(
    command: str, tmp_path: Path, capsys, monkeypatch
) -> None:
    import vlmvac.pipeline.runs
    import vlmvac.tools.export

    def bug(*a, **k):
        raise ValueError("operands could not be broadcast together")

    monkeypatch.setattr(vlmvac.pipeline.runs, "run_config", bug)
    monkeypatch.setattr(vlmvac.tools.export, "buffer_training_set", bug)
    args = [str(tmp_path / "x.png") if command == "predict" else str(tmp_path / "out")]
    with pytest.raises(ValueError, match="broadcast"):
        main([command, *args, "--run", "r", "--day", "1", "--storage", str(tmp_path)])
    assert capsys.readouterr().err == ""


def test_predict_before_its_day_ran_is_one_line_exit_2(tmp_path: Path, capsys, monkeypatch) -> None:
    from tiny import tiny_config

    import vlmvac.pipeline.runs

    cfg = tiny_config(tmp_path, method="naive", base="scratch")
    monkeypatch.setattr(vlmvac.pipeline.runs, "run_config", lambda storage, run_id: cfg)
    argv = ["predict", str(tmp_path / "x.png"), "--run", cfg.run_id, "--day", "2"]
    assert main([*argv, "--storage", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("vlmvac predict: no student checkpoint")
    assert f"for run {cfg.run_id} day 2 at " in err and err.endswith("run day 2 first"), err


def _disk_fills_at(n: int, monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """From the n-th fsync on, the disk is full (ENOSPC, as a full disk reports a write's blocks
    at fsync); the calls so far."""
    import errno

    calls: list[int] = []

    def fsync(fd: int) -> None:
        calls.append(fd)
        if len(calls) >= n:
            raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", fsync)
    return calls


def _one_line_full(capsys, *names: object) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert "no space left" in err and all(str(n) in err for n in names), err
    return err


def test_a_full_disk_in_export_is_one_line_exit_1_and_leaves_no_part_of_the_dataset(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    import numpy as np

    import vlmvac.tools.export as export
    from vlmvac.types import SUCK, Label, full_frame_box

    images = [np.full((32, 48, 3), 40 * i, np.uint8) for i in range(4)]
    label = Label("crumbs", "suck", 1, "gray carpet", full_frame_box(32, 48), np.array([SUCK]))
    ids = [f"f{i}" for i in range(4)]
    monkeypatch.setattr(export, "buffer_training_set", lambda *a: (ids, images, [label] * 4))
    out, kept = tmp_path / "yolo", tmp_path / "kept"
    (kept / "images" / "train").mkdir(parents=True)
    (kept / "notes.txt").write_text("mine")
    argv = ["export", str(out), "--run", "replay-s0", "--day", "1", "--storage", str(tmp_path)]
    with monkeypatch.context() as m:
        _disk_fills_at(5, m)  # the third image's PNG
        assert main(argv) == 1
        _one_line_full(capsys, out)
        assert not out.exists()  # no file of it: a dataset missing images would train on part
        argv[1] = str(kept)
        assert main(argv) == 1
        _one_line_full(capsys, kept)
        assert sorted(p.name for p in kept.rglob("*")) == ["images", "notes.txt", "train"]
    assert main(argv) == 0 and len(list(kept.rglob("*.png"))) == 4  # room again: all of it
    (tmp_path / "notes").write_text("a file, not a folder")
    argv[1] = str(tmp_path / "notes" / "yolo")
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot write the dataset" in err, err


def test_a_full_disk_in_predict_is_one_line_exit_1_and_no_png_is_half_written(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    from types import SimpleNamespace

    import numpy as np
    from fixtures.faults import png

    import vlmvac.pipeline.runs
    import vlmvac.student
    from vlmvac.types import Detections

    one = Detections(np.array([[1.0, 1.0, 8.0, 8.0]], np.float32), np.array([0.7]), np.array([0]))
    student = SimpleNamespace(predict=lambda images: [one] * len(images))
    monkeypatch.setattr(
        vlmvac.pipeline.runs, "run_config", lambda *a: SimpleNamespace(gate_threshold=0.9)
    )
    monkeypatch.setattr(vlmvac.student, "load_student", lambda *a: student)
    frames, out = tmp_path / "frames", tmp_path / "drawn"
    for i in range(16):
        png(frames / f"{i:02d}.png", 10 * i, (24, 32))
    _disk_fills_at(2, monkeypatch)  # the second PNG
    argv = ["predict", str(frames), "--run", "replay-s0", "--day", "1", "--out", str(out)]
    assert main([*argv, "--storage", str(tmp_path)]) == 1
    cap = capsys.readouterr()
    assert "drawn to" not in cap.out and cap.out.count("box(es)") == 1, cap.out
    err = cap.err.strip()
    assert len(err.splitlines()) == 1 and "no space left" in err and str(out / "01.png") in err
    assert [p.name for p in out.iterdir()] == ["00.png"]  # whole; the rest never begun
    (tmp_path / "file").write_text("")  # a drawings folder that cannot be made: one line too
    argv[-1] = str(tmp_path / "file" / "drawn")
    assert main([*argv, "--storage", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot draw to" in err and "Traceback" not in err, err


def test_a_full_disk_in_pretrain_is_one_line_exit_1_and_leaves_no_partial_base(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    import vlmvac.student.pretrain as pretrain

    cost = {"seconds": 1.0, "energy_j": 2.0, "energy_source": "estimate"}
    monkeypatch.setattr(pretrain, "pretrain", lambda spec, progress=False: {"cost": cost})

    def half(obj, path) -> None:
        Path(path).write_bytes(b"PK\3\4 half")  # torch writes some, then fails
        raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 64 vs 0")

    storage = tmp_path / "store"
    argv = ["pretrain", "--storage", str(storage)]
    base = storage / "base"
    with monkeypatch.context() as m:
        m.setattr(pretrain.torch, "save", half)
        assert main(argv) == 1
    _one_line_full(capsys, base)
    assert not [p.name for p in base.iterdir() if not p.name.endswith(".lock")]
    with monkeypatch.context() as m:  # the weights are written, the cost file beside them not
        _disk_fills_at(1, m)
        assert main(argv) == 1
    _one_line_full(capsys, base)
    assert not [p.name for p in base.iterdir() if not p.name.endswith(".lock")]
    assert main(argv) == 0  # room again: built whole
    assert {p.suffix for p in base.iterdir()} == {".pt", ".json", ".lock"}


def test_prefect_logs_keep_the_new_clear_errors_without_tracebacks() -> None:
    import logging

    from flows.errors import no_traceback as _no_traceback
    from vlmvac.sources import NoFramesDecoded
    from vlmvac.storage import StorageFull

    for exc in (StorageFull("no space left"), NoFramesDecoded("none read"), OSError(28, "full")):
        try:
            raise exc
        except Exception:
            record = logging.LogRecord("prefect.task_runs", 40, "", 0, "failed", (), sys.exc_info())
        assert _no_traceback(record) and record.exc_info is None


# ---------------------------------------------------------------- escaped output (issue 20)

NASTY = "nail\x00\x1b[31mred\x1b[0m\x07\x9b2J\u202eevil\ttab\nnl"


def _clean(text: str) -> None:
    from vlmvac.printable import _CONTROLS

    assert not _CONTROLS.search(text.replace("\n", "")), repr(text)


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["table", "csv", "json"])
def test_vlmvac_sql_escapes_control_characters(fmt: str, storage: Path, capsys) -> None:
    query = f"SELECT '{NASTY}' AS \"col\x1b[1m\", 1 AS n"
    assert main(["sql", query, "--storage", str(storage), "--format", fmt]) == 0
    out = capsys.readouterr().out
    _clean(out)
    assert "\\x1b[31mred" in out or "\\u001b[31mred" in out, out


def test_rich_tables_escape_control_characters_and_markup(capsys) -> None:
    from flows.terminal import print_rich_table

    print_rich_table(["item\x1b[2J"], [[NASTY], ["[red]not markup[/red]"]], "title")
    out = capsys.readouterr().out
    _clean(out)
    assert "\\x1b[31mred" in out and "[red]not markup[/red]" in out


def test_report_tables_escape_control_characters() -> None:
    from vlmvac.analysis import report

    text = report.format_table(["run\x1b[0m", "f1"], [[NASTY, 0.5]])
    _clean(text.replace("\n", ""))
    assert "\\x00" in text and "\\x1b[31m" in text and "\\u202e" in text


def test_clear_errors_are_printed_escaped(tmp_path: Path, capsys) -> None:
    argv = ["export", str(tmp_path / "out"), "--run", "nope\x1b[31m", "--day", "1"]
    assert main([*argv, "--storage", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    _clean(err.strip())
    assert "\\x1b[31m" in err


def test_escape_controls_keeps_printable_text() -> None:
    from vlmvac.printable import escape_controls

    assert escape_controls("crumbs, suck, 1, café floor Ω") == "crumbs, suck, 1, café floor Ω"
    every = "".join(map(chr, [*range(0x20), *range(0x7F, 0xA0)]))
    assert all(32 <= ord(c) < 127 for c in escape_controls(every))


# ---------------------------------------------------------------- tables wider than the terminal


@pytest.mark.parametrize(
    ("header", "row"),
    [
        (["long", "n"], ["ab" * 70, 1]),  # one value wider than the terminal
        (["id", "note"], ["r-" * 50, "x" * 90]),  # the first column and another, both too wide
        (["only"], ["z" * 200]),
    ],
)
def test_a_value_wider_than_the_terminal_folds_whole_in_its_cell(
    header: list[str], row: list, capsys, monkeypatch
) -> None:
    from flows.terminal import print_rich_table

    monkeypatch.setenv("COLUMNS", "80")
    print_rich_table(header, [row])
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert max(len(line) for line in lines) <= 80 and "…" not in out, out
    for i, value in enumerate(row):  # each cell's pieces, line by line, give the value whole
        pieces = [line.split("│")[i + 1].strip() for line in lines if line.count("│") > len(row)]
        assert "".join(pieces) == str(value), (value, out)
