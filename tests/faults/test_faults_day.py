"""An operating day under faults (issues 11, 20): deferred frames, changed settings, truncated
checkpoints, deleted images, undecodable days and a full disk."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from fixtures.faults import link_loop, png

from flows.cli import main
from vlmvac.pool import (
    Pool,
)

# ---------------------------------------------------------------- deferred frames, changed config


def _world_cfg(tmp_path: Path, **kw):
    from tiny import tiny_config

    base = dict(method="naive", frames_per_day=10, holdout_frames=0, base="scratch")
    return tiny_config(tmp_path / "store", **{**base, **kw})


def test_frames_deferred_twice_are_never_lost_and_the_room_is_the_days(tmp_path: Path) -> None:
    from vlmvac.pipeline.day import Day
    from vlmvac.sources.world import room_for_day

    cfg = _world_cfg(tmp_path, max_queries_per_day=2, gate_threshold=1.0, audit_fraction=0.0)
    rows = [Day.run(cfg, d) for d in (1, 2, 3)]
    frames = Pool(cfg.storage).read("frames").to_pylist()
    by_day = {d: [f for f in frames if f["day"] == d] for d in (1, 2, 3)}
    for d in (1, 2):
        deferred = {f["frame_id"] for f in by_day[d] if f["deferred"]}
        assert deferred and deferred <= {f["frame_id"] for f in by_day[d + 1]}
    assert len([f for f in by_day[3] if f["deferred"]]) == 30 - 6  # 2 asked a day, none lost
    assert [r["room"] for r in rows] == [room_for_day(d) for d in (1, 2, 3)]
    assert [r["queries"] for r in rows] == [2, 2, 2]


def test_a_changed_setting_on_a_finished_run_is_refused(tmp_path: Path, capsys) -> None:
    from vlmvac.pipeline.day import Day
    from vlmvac.pipeline.runs import RunConfigChanged, run_config

    cfg = _world_cfg(tmp_path, frames_per_day=4)
    Day.run(cfg, 1)
    changed = _world_cfg(tmp_path, frames_per_day=6, gate_threshold=0.5)
    with pytest.raises(RunConfigChanged, match="frames_per_day 4 -> 6.*--run-id.*--force"):
        Day.run(changed, 2)
    assert run_config(cfg.storage, cfg.run_id).frames_per_day == 4  # never overwritten
    Day.run(_world_cfg(tmp_path, frames_per_day=4, threads=1, teacher_concurrency=2), 2)
    argv = ["day", "--day", "2", "--method", "naive", "--storage", str(cfg.storage)]
    argv += ["--frames-per-day", "6", "--base", "scratch"]
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and "--run-id" in err
    argv[2] = "1"  # redoing day 1 alone would leave day 2 under the old settings
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and "--run-id" in err


def test_day_one_under_other_settings_never_relabels_the_later_days(tmp_path: Path) -> None:
    from vlmvac.pipeline.day import Day
    from vlmvac.pipeline.runs import RunConfigChanged, run_config

    cfg = _world_cfg(tmp_path, frames_per_day=4, epochs=0)
    Day.run(cfg, 1)
    changed = _world_cfg(tmp_path, frames_per_day=5, epochs=0)
    Day.run(changed, 1)  # only day 1 has finished: redoing it under new settings is fine
    assert run_config(cfg.storage, cfg.run_id).frames_per_day == 5
    Day.run(changed, 2)
    with pytest.raises(RunConfigChanged, match="frames_per_day 5 -> 4"):
        Day.run(cfg, 1)  # day 2 ran under 5 frames: the stored config must keep saying so
    assert run_config(cfg.storage, cfg.run_id).frames_per_day == 5
    Day.run(cfg, 1, restart=True)  # a backfill --force redoing every day from day 1
    assert run_config(cfg.storage, cfg.run_id).frames_per_day == 4


def test_a_day_that_fails_before_its_rows_leaves_the_stored_settings(
    tmp_path: Path, capsys
) -> None:
    from fixtures.faults import snapshot

    from vlmvac.pipeline.backends import build_backends
    from vlmvac.pipeline.day import Day
    from vlmvac.pipeline.runs import run_config
    from vlmvac.student import STUDENTS

    cfg = _world_cfg(tmp_path, frames_per_day=4, epochs=0)
    Day.run(cfg, 1)
    argv = ["backfill", "--methods", "naive", "--days", "1", "--force", "--base", "scratch"]
    argv += ["--frames-per-day", "4", "--storage", str(cfg.storage)]
    before = snapshot(cfg.storage)
    with pytest.raises(SystemExit) as e:
        main([*argv, "--student-weights", "/nonexistent/x.pt"])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and "--student-weights" in err, err
    assert snapshot(cfg.storage) == before  # refused before anything was written

    class Unloadable(STUDENTS[cfg.student]):
        @classmethod
        def from_config(cls, cfg, base=None):
            raise FileNotFoundError("weights not found: /nonexistent/x.pt")

    # the library: redoing day 1 from scratch under other settings, whose student never loads
    other = _world_cfg(tmp_path, frames_per_day=4, epochs=0, student_weights="/nonexistent/x.pt")
    with pytest.raises(FileNotFoundError):
        Day.run(other, 1, build_backends(other, student=Unloadable), restart=True)
    assert run_config(cfg.storage, cfg.run_id).student_weights is None  # untouched
    Day.run(cfg, 2)  # the next day, under the stored run's real settings


# ---------------------------------------------------------------- other crashes


def test_a_truncated_checkpoint_is_named_and_the_day_is_not_done(tmp_path: Path) -> None:
    from vlmvac.pipeline.day import Day
    from vlmvac.pipeline.runs import day_done, next_day
    from vlmvac.student import CheckpointError, checkpoint_path, load_student

    cfg = _world_cfg(tmp_path, frames_per_day=4)
    Day.run(cfg, 1)
    path = checkpoint_path(cfg, 1)
    assert day_done(cfg, 1)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    assert not day_done(cfg, 1) and next_day(cfg) == 1
    with pytest.raises(CheckpointError, match=f"{path}.*does not load"):
        load_student(cfg, 1)


def test_a_deleted_images_folder_is_one_clear_error(tmp_path: Path) -> None:
    from vlmvac.pipeline.day import Day
    from vlmvac.pool.images import MissingImageError

    cfg = _world_cfg(tmp_path, frames_per_day=4, max_queries_per_day=1, gate_threshold=1.0)
    Day.run(cfg, 1)
    shutil.rmtree(cfg.storage / "images")
    with pytest.raises(MissingImageError, match="deleted"):
        Day.run(cfg, 2)


# ---------------------------------------------------------------- nothing decoded, disk full (issue 20)


def _folder_cfg(tmp_path: Path, **kw):
    return _world_cfg(
        tmp_path,
        source=f"folder:{tmp_path / 'frames'}",
        gate_threshold=0.0,
        audit_fraction=0.0,
        **kw,
    )


def test_a_day_whose_frames_all_fail_to_decode_is_not_done_and_runs_again(tmp_path: Path) -> None:
    from vlmvac.pipeline.day import Day
    from vlmvac.pipeline.runs import day_done, next_day
    from vlmvac.sources import NoFramesDecoded

    (tmp_path / "frames").mkdir()
    for name in ("a.png", "b.jpg"):  # a mount not ready: names, no images
        (tmp_path / "frames" / name).write_bytes(b"\0" * 64)
    cfg = _folder_cfg(tmp_path)
    with pytest.raises(NoFramesDecoded, match="none of its 2 frame file.*a.png.*not done"):
        Day.run(cfg, 1)
    assert Pool(cfg.storage).read("daily_metrics").num_rows == 0
    assert not day_done(cfg, 1) and next_day(cfg) == 1
    png(tmp_path / "frames" / "a.png", 90, (96, 96))  # the mount came up
    row = Day.run(cfg, 1)
    assert row["frames"] == 1 and row["skipped"] == 1 and day_done(cfg, 1)


def test_a_stored_day_with_frames_given_and_none_read_is_not_done(tmp_path: Path) -> None:
    from vlmvac.pipeline.day import Day
    from vlmvac.pipeline.runs import day_done

    cfg = _world_cfg(tmp_path, frames_per_day=4)
    row = Day.run(cfg, 1)
    assert day_done(cfg, 1)
    pool = Pool(cfg.storage)
    pool.write_day("daily_metrics", cfg.run_id, 1, [{**row, "frames": 0, "skipped": 4}])
    assert not day_done(cfg, 1)


def test_a_full_disk_at_the_checkpoint_is_one_line_naming_the_storage(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from vlmvac.pipeline.day import Day
    from vlmvac.pipeline.runs import day_done
    from vlmvac.storage import StorageFull
    from vlmvac.student import checkpoint_path
    from vlmvac.student.builtin import BuiltinStudent

    def full(self, path) -> None:
        Path(path).write_bytes(b"PK\3\4 half")  # torch writes some, then fails
        raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 64 vs 0")

    monkeypatch.setattr(BuiltinStudent, "save", full)
    cfg = _world_cfg(tmp_path, frames_per_day=4)
    with pytest.raises(StorageFull, match="no space left") as e:
        Day.run(cfg, 1)
    path = checkpoint_path(cfg, 1)
    assert str(path) in str(e.value) and str(cfg.storage) in str(e.value)
    assert "\n" not in str(e.value)
    assert not path.exists() and not list(path.parent.glob("*.partial.pt"))  # nothing half-written
    assert not day_done(cfg, 1)
    monkeypatch.undo()
    Day.run(cfg, 1)
    assert day_done(cfg, 1)


def test_predict_exits_1_when_nothing_could_be_predicted(tmp_path: Path, capsys) -> None:
    from vlmvac.pipeline.day import Day

    cfg = _world_cfg(tmp_path, frames_per_day=4)
    Day.run(cfg, 1)
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "a.png").write_bytes(b"not a png")
    link_loop(junk / "loop.png")
    argv = ["predict", str(junk), "--run", cfg.run_id, "--day", "1", "--storage", str(cfg.storage)]
    assert main(argv) == 1
    out = capsys.readouterr()
    assert "nothing predicted" in out.err and "2 skipped" in out.err and "Traceback" not in out.err
    png(junk / "b.png", 90, (96, 96))
    assert main(argv) == 0
