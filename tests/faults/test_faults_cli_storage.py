"""The command line over bad storage (issue 20): a damaged partition, a missing S3 driver, a full
disk in every command: one line, no traceback, no half-written file."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
from fixtures.faults import first_partition, truncate

from flows.cli import main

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
