"""Days and the pool under faults: deferred frames, changed settings, damaged files, frame
folders, undecodable days, full disks, killed backfills.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
from fault_cases.common import (
    TINY,
    Cases,
    Outcome,
    cfg,
    cli,
    expect,
)
from fixtures.faults import link_loop

from vlmvac.pool import Pool

# ---------------------------------------------------------------- days and the pool


def deferred_twice(tmp: Path) -> None:
    from vlmvac.pipeline.day import Day
    from vlmvac.sources.world import room_for_day

    c = cfg(tmp, frames_per_day=10, max_queries_per_day=2, gate_threshold=1.0, audit_fraction=0)
    rows = [Day.run(c, d) for d in (1, 2, 3)]
    got = Pool(c.storage).read("frames").to_pylist()
    for d in (1, 2):
        carried = {f["frame_id"] for f in got if f["day"] == d and f["deferred"]}
        today = {f["frame_id"] for f in got if f["day"] == d + 1}
        expect(carried <= today, f"{len(carried - today)} deferred frames lost", "lost")
    expect([r["room"] for r in rows] == [room_for_day(d) for d in (1, 2, 3)], "wrong room")


def changed_config(tmp: Path) -> None:
    from vlmvac.pipeline.day import Day

    Day.run(cfg(tmp, frames_per_day=4), 1)
    argv = ["backfill", "--methods", "naive", "--days", "2", "--storage", str(tmp / "store")]
    argv += [f"--{k.replace('_', '-')}={v}" for k, v in TINY.items() if k != "method"]
    argv = [a.replace("--frames-per-day=6", "--frames-per-day=8") for a in argv]
    p = cli(argv, tmp)
    expect("--run-id" in p.stderr, p.stderr)
    stored = Pool(tmp / "store").read("runs").to_pylist()[-1]["config_json"]
    expect(json.loads(stored)["frames_per_day"] == 4, "the stored config was overwritten")


def truncated_checkpoint(tmp: Path) -> None:
    from vlmvac.pipeline.day import Day
    from vlmvac.pipeline.runs import day_done
    from vlmvac.student import CheckpointError, checkpoint_path, load_student

    c = cfg(tmp, frames_per_day=4)
    Day.run(c, 1)
    path = checkpoint_path(c, 1)
    path.write_bytes(path.read_bytes()[:1000])
    expect(not day_done(c, 1), "a truncated checkpoint counts as done")
    try:
        load_student(c, 1)
    except CheckpointError as e:
        expect(str(path) in str(e), "the error does not name the file")
    else:
        raise Outcome("silent", "a truncated checkpoint loaded")


def deleted_images(tmp: Path) -> None:
    from vlmvac.pipeline.day import Day
    from vlmvac.pool.images import MissingImageError

    c = cfg(tmp, frames_per_day=4, max_queries_per_day=1, gate_threshold=1.0)
    Day.run(c, 1)
    shutil.rmtree(c.storage / "images")
    try:
        Day.run(c, 2)
        raise Outcome("silent", "a day ran without its images")
    except MissingImageError as e:
        expect("deleted" in str(e), str(e))


def pool_case(kind: str) -> Callable[[Path], None]:
    def case(tmp: Path) -> None:
        from pool_rows import sample_rows

        from vlmvac.pool import query_readonly, refresh_catalog

        root = tmp / "store"
        pool = Pool(root)
        pool.write_day("frames", "replay-s0", 1, sample_rows("frames", 4, 1, "replay-s0"))
        part = next(root.rglob("part-0.parquet"))
        if kind == "stray":
            shutil.copy(part, part.with_name("part-0 (copy).parquet"))
            refresh_catalog(root)
            n = query_readonly(root, "SELECT count(*) FROM frames").rows[0][0]
            expect(n == 4, f"counted {n} rows, not 4")
        elif kind == "copied":
            refresh_catalog(root)
            shutil.copytree(root, tmp / "copy")
            part.write_bytes(b"gone")
            n = query_readonly(tmp / "copy", "SELECT count(*) FROM frames").rows[0][0]
            expect(n == 4, "the copy reads the original's files")
        elif kind == "damaged":
            from vlmvac.pool import DamagedPartitionError

            part.write_bytes(part.read_bytes()[:100])
            refresh_catalog(root)
            expect(query_readonly(root, "SELECT 42").rows[0][0] == 42, "SELECT 42 failed")
            try:
                query_readonly(root, "SELECT count(*) FROM frames")
                raise Outcome("silent", "a damaged partition was counted")
            except DamagedPartitionError as e:
                expect(str(part) in str(e) and "day 1" in str(e), f"not named: {e}")
            try:
                Pool(root).read("frames", run_id="replay-s0")
                raise Outcome("silent", "a damaged partition was read")
            except DamagedPartitionError as e:
                expect(str(part) in str(e), f"not named: {e}")
        elif kind == "write":
            from vlmvac.pool import ReadOnlyQueryError

            for sql in ("COPY frames TO '/tmp/x.csv'", "ATTACH 'x.db'", "INSTALL httpfs"):
                try:
                    query_readonly(root, sql)
                    raise Outcome("silent", f"ran {sql!r}")
                except ReadOnlyQueryError:
                    pass

    return case


def folder_case(kind: str) -> Callable[[Path], None]:
    def case(tmp: Path) -> None:
        from vlmvac.sources import FrameSourceError, make_source

        root = tmp / "frames"
        root.mkdir()
        img = np.zeros((8, 8, 3), np.uint8)
        if kind == "hidden":
            cv2.imwrite(str(root / "a.png"), img)
            (root / ".thumbs").mkdir()
            cv2.imwrite(str(root / ".thumbs" / "a.png"), img)
            expect(len(make_source(f"folder:{root}").load_day(1).frames) == 1, "images hidden")
        elif kind == "natural":
            for d in ("day10", "day2"):
                (root / d).mkdir()
                cv2.imwrite(str(root / d / f"{d}.png"), img)
            got = make_source(f"folder:{root}").load_day(1).frames[0].frame_id
            expect("day2" in got, f"day 1 is {got}")
        elif kind == "empty":
            try:
                make_source(f"folder:{root}").load_day(1)
                raise Outcome("silent", "an empty folder made a day")
            except FrameSourceError:
                pass
        elif kind == "fifo":
            cv2.imwrite(str(root / "a.png"), img)
            os.mkfifo(root / "cam.png")
            day = make_source(f"folder:{root}").load_day(1)
            expect([f.frame_id for f in day.frames] == ["a.png"], f"frames {day.frames}")
            expect([n for n, _ in day.skipped] == ["cam.png"], f"skipped {day.skipped}")
            expect("not a regular file" in day.skipped[0][1], day.skipped[0][1])
        elif kind in ("loop", "dangling", "device"):
            cv2.imwrite(str(root / "a.png"), img)
            odd = root / "odd.png"
            if kind == "loop":
                link_loop(odd)
            elif kind == "dangling":
                os.symlink(root / "gone.png", odd)
            else:
                os.symlink("/dev/null", odd)
            day = make_source(f"folder:{root}").load_day(1)
            expect([f.frame_id for f in day.frames] == ["a.png"], f"frames {day.frames}")
            expect([n for n, _ in day.skipped] == ["odd.png"], f"skipped {day.skipped}")
        elif kind == "loop day":
            (root / "day1").mkdir()
            cv2.imwrite(str(root / "day1" / "a.png"), img)
            link_loop(root / "day2")
            src = make_source(f"folder:{root}")
            expect([p.name for p in src.day_dirs()] == ["day1"], f"days {src.day_dirs()}")
        elif kind == "no image":
            (root / "notes.txt").write_text("x")
            link_loop(root / "loop.png")
            try:
                make_source(f"folder:{root}")
                raise Outcome("silent", "a folder with no image was taken")
            except FrameSourceError as e:
                expect("no image files" in str(e), str(e))

    return case


def killed_backfill(sig: int) -> Callable[[Path], None]:
    def case(tmp: Path) -> None:
        from test_faults_cli_signals import (
            test_killing_a_backfill_reaps_its_temporary_prefect_server as t,
        )

        try:
            t(tmp, sig)
        except AssertionError as e:
            raise Outcome("lost" if "outlived" in str(e) else "silent", str(e)) from None

    return case


# ---------------------------------------------------------------- issue 20: days that read nothing, full disks


def undecodable_day(tmp: Path) -> None:
    """Frames given and none decoded: the day raises, writes nothing, and runs again once fixed."""
    from vlmvac.pipeline.day import Day
    from vlmvac.pipeline.runs import day_done
    from vlmvac.sources import NoFramesDecoded

    (tmp / "frames").mkdir()
    for name in ("a.png", "b.png"):
        (tmp / "frames" / name).write_bytes(b"\0" * 64)
    c = cfg(tmp, source=f"folder:{tmp / 'frames'}", gate_threshold=0.0, audit_fraction=0.0)
    try:
        Day.run(c, 1)
        raise Outcome("silent", "a day with no frame read finished")
    except NoFramesDecoded as e:
        expect("not done" in str(e), str(e))
    expect(not day_done(c, 1), "the day counts as done")
    expect(not (c.storage / "pool" / "daily_metrics").exists(), "a metrics row was written")
    cv2.imwrite(str(tmp / "frames" / "a.png"), np.full((32, 32, 3), 90, np.uint8))
    row = Day.run(c, 1)
    expect(row["frames"] == 1 and row["skipped"] == 1 and day_done(c, 1), f"rerun: {row}")


def undecodable_day_cli(tmp: Path) -> None:
    """The same through `vlmvac day` and Prefect: exit 1, one line, no traceback."""
    (tmp / "frames").mkdir()
    (tmp / "frames" / "a.png").write_bytes(b"\0" * 64)
    argv = ["day", "--day", "1", "--source", f"folder:{tmp / 'frames'}", "--gate-threshold", "0"]
    # photos have no truth, so a real teacher (never reached: no frame decodes)
    argv += ["--teacher", "openai", "--teacher-base-url", "http://127.0.0.1:9/v1"]
    argv += ["--storage", str(tmp / "store")]
    argv += [f"--{k.replace('_', '-')}={v}" for k, v in TINY.items()]
    p = cli(argv, tmp, want=1, limit=300)
    expect("none of its 1 frame file" in p.stderr, f"no clear message: {p.stderr[-300:]}")
    expect(not (tmp / "store" / "pool" / "daily_metrics").exists(), "the day was recorded")


def skipped_into_frames_error(tmp: Path) -> None:
    """A link loop, a FIFO and a dangling link in a real day land in frames.error."""
    from vlmvac.pipeline.day import Day

    (tmp / "frames").mkdir()
    cv2.imwrite(str(tmp / "frames" / "a.png"), np.full((32, 32, 3), 90, np.uint8))
    link_loop(tmp / "frames" / "loop.png")
    os.mkfifo(tmp / "frames" / "cam.png")
    os.symlink(tmp / "gone.png", tmp / "frames" / "gone.png")
    c = cfg(tmp, source=f"folder:{tmp / 'frames'}", gate_threshold=0.0, audit_fraction=0.0)
    row = Day.run(c, 1)
    got = {r["frame_id"]: r["error"] for r in Pool(c.storage).read("frames").to_pylist()}
    expect(row["frames"] == 1 and row["skipped"] == 3, f"counted {row}")
    expect(sorted(k for k, v in got.items() if v) == ["cam.png", "gone.png", "loop.png"], str(got))


def _tmpfs(where: Path, size: str) -> bool:
    """Mount a tmpfs of `size` at `where` (root only); False where that is not allowed."""
    where.mkdir()
    if os.geteuid() != 0 or not shutil.which("mount"):
        return False
    return (
        subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True
        ).returncode
        == 0
    )


def _fill(folder: Path) -> Path:
    """Write a file under `folder` until its filesystem is full (unbuffered: every byte that
    fits is written); the file."""
    filler = folder / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    try:
        for size in (1 << 20, 1 << 12, 1):
            try:
                while True:
                    os.write(fd, b"\0" * size)
            except OSError:
                pass
    finally:
        os.close(fd)
    return filler


def disk_full(tmp: Path) -> None:
    """A disk that fills while the checkpoint is written: real ENOSPC on a tmpfs (as root), else
    torch's error raised by hand; one line naming the storage, nothing half-written, a re-run
    completes."""
    from vlmvac.pipeline.day import Day
    from vlmvac.pipeline.runs import day_done
    from vlmvac.pool import check_partitions
    from vlmvac.storage import StorageFull
    from vlmvac.student import builtin

    mnt = tmp / "mnt"
    real = _tmpfs(mnt, "64m")
    c = cfg(mnt if real else tmp, frames_per_day=4)
    save = builtin.BuiltinStudent.save

    def full_save(self, path) -> None:
        if real:
            _fill(mnt)
            return save(self, path)
        raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 64 vs 0")

    builtin.BuiltinStudent.save = full_save
    try:
        try:
            Day.run(c, 1)
            raise Outcome("silent", "a day finished on a full disk")
        except StorageFull as e:
            text = str(e)
            expect("no space left" in text and str(c.storage) in text and "\n" not in text, text)
        finally:
            builtin.BuiltinStudent.save = save
        expect(not day_done(c, 1), "the day counts as done")
        partial = [p for p in c.storage.rglob("*") if ".partial" in p.name or p.suffix == ".tmp"]
        expect(not partial, f"half-written: {partial}", "lost")
        check_partitions(c.storage)
        (mnt / "filler").unlink(missing_ok=True)
        Day.run(c, 1)
        expect(day_done(c, 1), "the re-run did not finish the day")
    finally:
        if real:
            subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def day_and_pool_cases(tmp_root: Path) -> Cases:
    """Days and the pool under faults: deferred frames, changed settings, damaged files, disks."""
    return [
        ("frames deferred twice", deferred_twice, 300),
        ("changed config on a finished run", changed_config, 300),
        ("truncated checkpoint", truncated_checkpoint, 120),
        ("deleted images folder", deleted_images, 120),
        ("stray part-0 (copy).parquet", pool_case("stray"), 60),
        ("copied storage folder", pool_case("copied"), 60),
        ("damaged partition: named where read", pool_case("damaged"), 60),
        ("sql writes and escapes", pool_case("write"), 60),
        ("no frame decoded: not done, re-run", undecodable_day, 120),
        ("no frame decoded: vlmvac day exits 1", undecodable_day_cli, 300),
        ("disk full at the checkpoint", disk_full, 180),
        ("SIGTERM to a backfill: its Prefect server stops", killed_backfill(signal.SIGTERM), 240),
        ("SIGKILL to a backfill: its Prefect server stops", killed_backfill(signal.SIGKILL), 240),
    ]


def frame_folder_cases(tmp_root: Path) -> Cases:
    """Frame folders: hidden, natural order, empty, FIFOs, link loops, dangling links, devices."""
    return [
        ("hidden subfolder", folder_case("hidden"), 30),
        ("day10 before day2", folder_case("natural"), 30),
        ("empty folder", folder_case("empty"), 30),
        ("FIFO named cam.png", folder_case("fifo"), 30),
        ("symlink loop named odd.png", folder_case("loop"), 30),
        ("dangling link named odd.png", folder_case("dangling"), 30),
        ("device named odd.png", folder_case("device"), 30),
        ("symlink loop where a day folder is", folder_case("loop day"), 30),
        ("folder with no image refused", folder_case("no image"), 30),
        ("loop, FIFO, dangling link in frames.error", skipped_into_frames_error, 120),
    ]
