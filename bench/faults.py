"""The adversarial set of issues 11 and 20: bad input and faults against tmp storage and a
loopback teacher.

python bench/faults.py   # one line per case, then one JSON line of counts
python bench/faults.py frame_folder_cases command_lines   # only these sections

Each case is a CLI call in a subprocess, a library call in a thread, or one of the batch of
command lines that one subprocess runs through `main()` in turn (`--batch`: one torch import for
them all, each with its own alarm), with a time limit. It is `clean` when it gives the clear
error or the recorded state it should, `traceback` when a traceback shows, `silent` when it
succeeds wrongly (exit 0, a wrong count, a message that does not name the bad option), `lost`
when data that should be in the pool is not, `hung` when it runs past its limit, and `leak` when
the API key shows in what it printed or wrote.

Cases come in sections (`SECTIONS`, each a function of the temp root giving its cases); a new
section goes at the end of that list.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]
os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from fixtures.faults import BAD_COMMAND_LINES, bad_argv, link_loop, truncate  # noqa: E402
from openai_stub import Drip, Error, Hang, OpenAIStub, Raw, Reply, rate_limited  # noqa: E402
from tiny import TINY as TEST_TINY  # noqa: E402

from vlmvac.config import RunConfig  # noqa: E402
from vlmvac.pool import Pool  # noqa: E402

GOOD = "nails, avoid, 2, wooden floor"
# The tests' tiny run, smaller still: 6 frames, no held-out scoring, no base to pretrain.
TINY = {**TEST_TINY, "method": "naive", "frames_per_day": 6, "holdout_frames": 0, "base": "scratch"}


class Outcome(Exception):
    """A case's verdict other than clean."""

    def __init__(self, kind: str, why: str):
        super().__init__(why)
        self.kind = kind


def expect(ok: bool, why: str, kind: str = "silent") -> None:
    """Raise the verdict `kind` unless `ok`."""
    if not ok:
        raise Outcome(kind, why)


def cli(argv: list[str], tmp: Path, want: int = 2, limit: float = 120, env: dict | None = None):
    """Run `vlmvac ARGV`; clean when it exits `want` with one line on stderr and no traceback."""
    e = {k: v for k, v in os.environ.items() if k not in ("PREFECT_API_URL", "OPENAI_API_KEY")}
    e.update(PREFECT_HOME=str(tmp / "prefect"), PYTHONPATH=str(ROOT), **(env or {}))
    try:
        p = subprocess.run(
            [sys.executable, "-m", "vlmvac_flows.cli", *argv],
            cwd=ROOT,
            env=e,
            capture_output=True,
            text=True,
            timeout=limit,
        )
    except subprocess.TimeoutExpired:
        raise Outcome("hung", f"still running after {limit:g} s") from None
    expect("Traceback" not in p.stderr + p.stdout, p.stderr[-300:], "traceback")
    expect(p.returncode == want, f"exit {p.returncode}, wanted {want}: {p.stderr[-200:]}")
    if want == 2:
        expect(len(p.stderr.strip().splitlines()) == 1, f"not one line: {p.stderr[-300:]}")
    return p


def cfg(tmp: Path, **kw) -> RunConfig:
    """A tiny run under tmp/store."""
    return RunConfig(storage=tmp / "store", **{**TINY, **kw})


def dead_url() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"http://127.0.0.1:{s.getsockname()[1]}/v1"


def frames(n: int):
    from vlmvac.types import Frame

    rng = np.random.default_rng(0)
    return [Frame(f"f{i}", rng.integers(0, 255, (16, 16, 3), np.uint8), 1) for i in range(n)]


# ---------------------------------------------------------------- the teacher


def teacher_breaker(action, url: str | None = None, **kw) -> Callable[[Path], None]:
    def case(tmp: Path) -> None:
        from vlmvac.teacher import OpenAIVLM, SimulatedGrounder, query_frames

        with OpenAIStub(default=action) as stub:
            vlm = OpenAIVLM(
                base_url=url or stub.base_url, api_key="sk-x", sleep=lambda s: None, **kw
            )
            res = query_frames(frames(8), vlm, SimulatedGrounder(), concurrency=1, breaker=3)
        expect(all(r.status == "failed" for r in res), "a failure recorded as an answer")
        expect(all("circuit breaker" in r.error for r in res[3:]), "the breaker never opened")

    return case


def teacher_day(action, want: str) -> Callable[[Path], None]:
    """A day against a broken endpoint: the CLI exits 1 and nothing is written."""

    def case(tmp: Path) -> None:
        with OpenAIStub(default=action) as stub:
            argv = ["day", "--day", "1", "--teacher", "openai", "--teacher-base-url"]
            argv += [stub.base_url, "--gate-threshold", "1", "--audit-fraction", "0"]
            argv += ["--teacher-timeout-s", "0.3", "--storage", str(tmp / "store")]
            argv += [f"--{k.replace('_', '-')}={v}" for k, v in TINY.items()]
            p = cli(argv, tmp, want=1, limit=240)
        expect(want in p.stderr, f"no clear message: {p.stderr[-200:]}")
        expect(Pool(tmp / "store").read("daily_metrics").num_rows == 0, "the day was recorded")

    return case


def partial_failures_rerun(tmp: Path) -> None:
    from vlmvac.pipeline.day import Day
    from vlmvac.pipeline.runs import day_done

    with OpenAIStub([Error(400)] + [Error(500)] * 5, default=Reply(GOOD)) as stub:
        c = cfg(tmp, teacher="openai", teacher_base_url=stub.base_url, gate_threshold=1.0)
        c.audit_fraction, c.teacher_concurrency = 0.0, 1
        row = Day.run(c, 1)
        expect(row["failed"] == 2 and row["queries"] == 4, f"counted {row}")
        expect(not day_done(c, 1), "a day with failed requests counted as done")
        row = Day.run(c, 1)
        expect(row["failed"] == 0 and day_done(c, 1), "the failed frames were not asked again")


def cache_endpoint_and_garbage(tmp: Path) -> None:
    from vlmvac.teacher import CachedTeacher, OpenAIVLM, ReplyCache, TeacherBadReply

    cache, f = ReplyCache(tmp / "cache"), frames(1)[0]
    with OpenAIStub([Raw(b"<html></html>")], default=Reply(GOOD)) as a:
        t = CachedTeacher(OpenAIVLM(base_url=a.base_url, api_key="sk-x"), cache)
        try:
            t.ask(f)
            raise Outcome("silent", "an HTML 200 was taken as an answer")
        except TeacherBadReply:
            pass
        expect(len(cache) == 0, "garbage was cached")
        t.ask(f)
        with OpenAIStub(default=Reply("crumbs, suck, 1, gray carpet")) as b:
            CachedTeacher(OpenAIVLM(base_url=b.base_url, api_key="sk-x"), cache).ask(f)
            expect(len(b.requests) == 1, "another endpoint was answered from the cache")


def huge_reply(tmp: Path) -> None:
    from vlmvac.pool.rows import experience_row, run_keys
    from vlmvac.teacher import SimulatedGrounder, query_frames

    with OpenAIStub(default=Reply("nail, avoid, 1, " + "wood " * 400_000)) as stub:
        from vlmvac.teacher import OpenAIVLM

        [r] = query_frames(
            frames(1), OpenAIVLM(base_url=stub.base_url, api_key="sk-x"), SimulatedGrounder()
        )
    expect(r.status == "parse_error", f"a 2 MB reply is {r.status}")
    row = experience_row(run_keys("r", "naive", 0, 1), r, "ab" * 32, False, None)
    expect(len(row["raw_answer"]) < 5000, "a 2 MB raw answer stored whole")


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
        from test_pool import sample_rows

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
        from test_faults_cli import test_killing_a_backfill_reaps_its_temporary_prefect_server as t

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


# ---------------------------------------------------------------- the batch of command lines

NASTY = "nail\x00\x1b[31mred\x1b[0m\x07\x9b2J"


def _batch_paths(root: Path) -> dict[str, str]:
    """Where the batch's storages go (made by `_make_batch_storage` when the batch runs)."""
    names = ("damaged", "nasty", "trained", "junk")
    return {n.upper(): str(root / n) for n in names} | {"RUN": "naive-s0"}


def _make_batch_storage(paths: dict[str, str]) -> None:
    """A storage with a damaged partition, one with a stored answer holding control characters,
    one with a finished tiny day to predict from, and a folder of unreadable images."""
    from test_pool import sample_rows

    from vlmvac.pipeline.day import Day

    damaged = Path(paths["DAMAGED"])
    pool = Pool(damaged)
    for d in (1, 2):
        for table, n in (("frames", 4), ("daily_metrics", 1)):
            pool.write_day(table, "naive-s0", d, sample_rows(table, n, d, "naive-s0"))
    truncate(damaged / DAMAGED_PART)
    rows = sample_rows("experiences", 2, 1, "replay-s0")
    rows[0]["raw_answer"] = NASTY
    Pool(paths["NASTY"]).write_day("experiences", "replay-s0", 1, rows)
    Day.run(RunConfig(storage=Path(paths["TRAINED"]), **{**TINY, "frames_per_day": 4}), 1)
    junk = Path(paths["JUNK"])
    junk.mkdir()
    (junk / "a.png").write_bytes(b"not a png")
    link_loop(junk / "loop.png")


DAMAGED_PART = "pool/daily_metrics/robot_id=robot-0/run_id=naive-s0/day=2/part-0.parquet"


def _batch_jobs(root: Path) -> list[dict]:
    """Every command line of the batch: {name, argv, want, says, block, plain}."""
    jobs = []
    for i, (argv, says) in enumerate(BAD_COMMAND_LINES):
        tmp = root / f"bad-{i}"
        tmp.mkdir()
        full = bad_argv(argv, tmp)
        jobs.append(
            {
                "name": "cli " + " ".join(a if len(a) < 30 else "..." for a in argv),
                "argv": full,
                "want": 2,
                "says": bad_argv([says], tmp)[0],
            }
        )
    st = _batch_paths(root / "batch")
    # not sql: it reads S3 over pyarrow's own client, no fsspec driver (it would go online)
    for argv in (
        ["report"],
        ["backfill"],
        ["day", "--day", "1"],
        ["predict", "x.png", "--run", "r", "--day", "1"],
        ["export", "out", "--run", "r", "--day", "1"],
        ["cluster-eval"],
    ):
        jobs.append(
            {
                "name": f"s3 without s3fs: {argv[0]}",
                "argv": [*argv, "--storage", "s3://b/p"],
                "want": 2,
                "says": "fsspec driver",
                "block": ["s3fs"],
            }
        )
    bad = DAMAGED_PART
    jobs.append(
        {
            "name": "damaged daily_metrics: backfill refuses before Prefect",
            "argv": ["backfill", "--methods", "naive", "--days", "3", "--storage", st["DAMAGED"]],
            "want": 2,
            "says": bad,
            "forbid": ["flows.backfill:backfill"],
        }
    )
    jobs.append(
        {
            "name": "damaged daily_metrics: report in one line",
            "argv": ["report", "--no-plots", "--storage", st["DAMAGED"]],
            "want": 2,
            "says": bad,
        }
    )
    for fmt in ("table", "csv", "json"):
        jobs.append(
            {
                "name": f"control characters in a stored answer: sql --format {fmt}",
                "argv": [
                    "sql",
                    "SELECT raw_answer FROM experiences",
                    "--format",
                    fmt,
                    "--storage",
                    st["NASTY"],
                ],
                "want": 0,
                "says": "31mred",
                "plain": True,
            }
        )
    jobs.append(
        {
            "name": "predict with no readable image exits 1",
            "argv": [
                "predict",
                st["JUNK"],
                "--run",
                st["RUN"],
                "--day",
                "1",
                "--storage",
                st["TRAINED"],
            ],
            "want": 1,
            "says": "nothing predicted",
        }
    )
    return jobs


def _batch_main() -> int:
    """`--batch`: run the JSON list of jobs on stdin through `main()`, one after another; the
    results (code, stdout, stderr) as JSON on stdout."""
    import contextlib
    import io
    import traceback

    from flows.cli import main as cli_main
    from vlmvac import storage

    class Alarm(BaseException):
        pass

    def ring(*_):
        raise Alarm

    signal.signal(signal.SIGALRM, ring)
    results, real_stdout = [], sys.stdout
    for job in json.load(sys.stdin):
        forbidden = _forbid(job.get("forbid", []))
        saved = {m: sys.modules.get(m) for m in job.get("block", [])}
        for m in saved:
            sys.modules[m] = None  # its import raises ImportError
        storage._FILESYSTEMS.clear()
        out, err = io.StringIO(), io.StringIO()
        env = {k: os.environ.get(k) for k in job.get("env", {})}
        os.environ.update(job.get("env", {}))
        signal.alarm(int(job.get("limit", 60)))
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                code = cli_main(job["argv"])
        except SystemExit as e:
            code = e.code
        except Alarm:
            code = "hung"
        except BaseException:
            err.write(traceback.format_exc())
            code = None
        finally:
            signal.alarm(0)
            for k, v in env.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
            for (mod, name), value in forbidden.items():
                setattr(mod, name, value)
            for m, mod in saved.items():
                if mod is None:
                    sys.modules.pop(m, None)
                else:
                    sys.modules[m] = mod
        results.append(
            {
                "code": code,
                "out": out.getvalue(),
                "err": err.getvalue(),
            }
        )
    json.dump(results, real_stdout)
    return 0


def _forbid(targets: list[str]) -> dict:
    """Replace each `module:function` (those importable) with one that raises; the originals."""
    import importlib

    def started(*a, **k):
        raise SystemError("the flow started: the refusal came too late")

    saved = {}
    for target in targets:
        module, _, name = target.partition(":")
        try:
            mod = importlib.import_module(module)
        except ImportError:
            continue
        saved[mod, name] = getattr(mod, name)
        setattr(mod, name, started)
    return saved


_BATCH: dict[str, dict[int, dict]] = {}


def _run_batch(root: Path, jobs: list[dict], make: Callable[[Path], None] | None = None) -> None:
    """Run the batch once (on the first of its cases) in one subprocess; results by index.
    `make` makes its storages (default: those of `_make_batch_storage`)."""
    if str(root) in _BATCH:
        return
    if make is None:
        _make_batch_storage(_batch_paths(root / "batch"))
    else:
        make(root)
    e = {k: v for k, v in os.environ.items() if k not in ("PREFECT_API_URL", "OPENAI_API_KEY")}
    e.update(PREFECT_HOME=str(root / "prefect"), PYTHONPATH=f"{ROOT}:{ROOT / 'tests'}")
    p = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--batch"],
        input=json.dumps(jobs),
        cwd=ROOT,
        env=e,
        capture_output=True,
        text=True,
        timeout=60 + 60 * len(jobs),
    )
    if p.returncode:
        raise Outcome("traceback", f"the batch failed: {p.stderr[-500:]}")
    _BATCH[str(root)] = dict(enumerate(json.loads(p.stdout)))


def batch_case(
    root: Path, jobs: list[dict], i: int, make: Callable[[Path], None] | None = None
) -> Callable[[Path], None]:
    def case(tmp: Path) -> None:
        _run_batch(root, jobs, make)
        job, r = jobs[i], _BATCH[str(root)][i]
        both = r["err"] + r["out"]
        expect(r["code"] != "hung", "still running at its alarm", "hung")
        expect(r["code"] is not None and "Traceback" not in both, r["err"][-300:], "traceback")
        expect(
            r["code"] == job["want"], f"exit {r['code']}, wanted {job['want']}: {r['err'][-200:]}"
        )
        if job["want"]:
            lines = r["err"].strip().splitlines()
            expect(len(lines) == 1, f"not one line: {r['err'][-300:]}")
        text = r["out"] if job.get("plain") else r["err"]
        expect(job["says"] in text, f"does not say {job['says']!r}: {text[-200:]}")
        if job.get("plain"):
            raw = [c for c in r["out"] if ord(c) < 32 and c != "\n" or 0x7F <= ord(c) < 0xA0]
            expect(not raw, f"printed raw control characters {raw[:5]}")
        for secret in job.get("hides", []):
            expect(secret not in both, f"shows {secret!r}: {both[-200:]}", "leak")

    return case


# ---------------------------------------------------------------- the cases, section by section

Cases = list[tuple[str, Callable[[Path], None], float]]


def command_lines(tmp_root: Path) -> Cases:
    """Bad values, missing drivers, damaged pools, escaped output: one subprocess for them all."""
    root = tmp_root / "batch-root"
    root.mkdir()
    jobs = _batch_jobs(root)
    return [
        (job["name"], batch_case(root, jobs, i), 60 + 20 * len(jobs) if i == 0 else 60)
        for i, job in enumerate(jobs)
    ]


def teacher_cases(tmp_root: Path) -> Cases:
    """A broken teacher endpoint: the breaker, failed days, the cache, huge replies."""
    stub = [
        ("401", Error(401), {}),
        ("403", Error(403), {}),
        ("unknown model 404", Error(404), {}),
        ("500s", Error(500), {"max_retries": 2}),
        ("empty 200", Raw(b""), {}),
        ("HTML 200", Raw(b"<html>hi</html>"), {}),
        ("JSON not a completion", Raw(b'{"a": 1}', "application/json"), {}),
        ("not JSON", Raw(b"{", "application/json"), {}),
        ("hang", Hang(5), {"timeout_s": 0.2}),
    ]
    out: Cases = [(f"teacher breaker: {n}", teacher_breaker(a, **kw), 60) for n, a, kw in stub]
    out.append(
        ("teacher breaker: connection refused", teacher_breaker(Reply(GOOD), dead_url()), 60)
    )
    out.append(("day with a 401 teacher", teacher_day(Error(401), "HTTP 401"), 300))
    out.append(("day with a hanging teacher", teacher_day(Hang(5), "TeacherTimeout"), 300))
    out += [
        ("a few failures: not done, re-asked", partial_failures_rerun, 120),
        ("reply cache: endpoint and garbage", cache_endpoint_and_garbage, 60),
        ("a 2 MB reply", huge_reply, 60),
    ]
    return out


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


# New sections go at the end (the deadlines section of the teacher, for one).
SECTIONS: list[Callable[[Path], Cases]] = [
    command_lines,
    frame_folder_cases,
    day_and_pool_cases,
    teacher_cases,
]


def cases(tmp_root: Path, only: list[str] | None = None) -> Cases:
    """Every case of every section (or of the sections named in `only`), in order."""
    return [c for sec in SECTIONS if not only or sec.__name__ in only for c in sec(tmp_root)]


# ---------------------------------------------------------------- deadlines on teacher waits


def _timed_batch(action, limit: float, **kw) -> tuple[list, int, float]:
    """query_frames over 8 frames (4 in flight, breaker 5) against `action`: results, requests, s."""
    from vlmvac.deadline import pause
    from vlmvac.teacher import OpenAIVLM, SimulatedGrounder, query_frames

    with OpenAIStub(default=action) as stub:
        vlm = OpenAIVLM(base_url=stub.base_url, api_key="sk-x", sleep=pause, **kw)
        t0 = time.monotonic()
        res = query_frames(frames(8), vlm, SimulatedGrounder(), concurrency=4, breaker=5)
        took = time.monotonic() - t0
        asked = len(stub.requests)
    expect(all(r.status == "failed" for r in res), "a failure recorded as an answer")
    expect(took < limit, f"took {took:.1f} s, bound {limit:g} s", "hung")
    return res, asked, took


def teacher_bounded(action, limit: float, says: str, **kw) -> Callable[[Path], None]:
    """8 frames against a broken endpoint end within `limit` s, each failure saying `says`."""

    def case(tmp: Path) -> None:
        res, _, _ = _timed_batch(action, limit, **kw)
        expect(any(says in r.error for r in res), f"no {says!r}: {res[0].error[:200]}")

    return case


def retry_after_an_hour(tmp: Path) -> None:
    res, asked, _ = _timed_batch(rate_limited(3600), 3)
    expect(asked <= 4, f"{asked} requests after a Retry-After of an hour")
    expect(any("Retry-After" in r.error and "3600" in r.error for r in res), res[0].error[:200])


def retry_of_a_stopped_day(tmp: Path) -> None:
    """The query-teacher task does not ask a day again once its breaker opened."""
    with OpenAIStub(default=Error(500)) as stub:
        argv = ["day", "--day", "1", "--teacher", "openai", "--teacher-base-url"]
        argv += [stub.base_url, "--gate-threshold", "1", "--audit-fraction", "0"]
        argv += ["--teacher-timeout-s", "0.2", "--teacher-breaker", "2"]
        argv += ["--teacher-concurrency", "1", "--storage", str(tmp / "store")]
        argv += [f"--{k.replace('_', '-')}={v}" for k, v in TINY.items()]
        p = cli(argv, tmp, want=1, limit=240)
        asked = len(stub.requests)
    expect("circuit breaker" in p.stderr, f"no clear message: {p.stderr[-200:]}")
    expect(asked == 6, f"{asked} requests: 2 frames x 3 tries once is 6 (the task retried?)")


def non_ascii_key(tmp: Path) -> None:
    from vlmvac.teacher import OpenAIVLM, TeacherError

    key = "sk-caf\u00e9\u201d"
    try:
        OpenAIVLM(base_url=dead_url(), api_key=key)
    except TeacherError as e:
        expect("non-ASCII" in str(e) and key not in str(e), str(e)[:200])
    else:
        raise Outcome("silent", "a non-ASCII key was accepted")


def infinite_timeout(tmp: Path) -> None:
    from vlmvac.teacher import OpenAIVLM, TeacherError

    try:
        OpenAIVLM(base_url=dead_url(), api_key="sk-x", timeout_s=float("inf"))
    except TeacherError as e:
        expect("finite" in str(e), str(e)[:200])
    else:
        raise Outcome("silent", "timeout_s=inf was accepted")


def sigterm_in_a_backoff(tmp: Path) -> None:
    sys.path.insert(0, str(ROOT / "tests"))
    from test_teacher_deadlines import test_sigterm_stops_a_backfill_in_a_backoff_within_5_s as t

    try:
        t(tmp)
    except AssertionError as e:
        raise Outcome("hung", str(e)[:300]) from None


def deadline_cases(tmp_root: Path) -> Cases:
    """Issue 20's hung teachers: each fails within its bound (small timeouts)."""
    drip, dead = Drip(GOOD, interval_s=1.0), Hang(60)
    return [
        ("teacher drips its body 1 byte/s", teacher_bounded(drip, 6, "Timeout", timeout_s=0.5), 30),
        ("teacher never sends headers", teacher_bounded(dead, 5, "Timeout", timeout_s=0.3), 30),
        ("429 forever", teacher_bounded(rate_limited(), 12, "HTTP 429", backoff_s=0.1), 30),
        ("429 with Retry-After 3600", retry_after_an_hour, 30),
        ("500 forever", teacher_bounded(Error(500), 12, "HTTP 500", backoff_s=0.1), 30),
        ("query-teacher retry after the breaker", retry_of_a_stopped_day, 300),
        ("SIGTERM in a 429 backoff", sigterm_in_a_backoff, 300),
        ("non-ASCII API key", non_ascii_key, 30),
        ("--teacher-timeout-s inf in the client", infinite_timeout, 30),
    ]


SECTIONS.append(deadline_cases)


# ---------------------------------------------------------------- issue 32: a fresh round
# Other values and replies than tests/test_faults_*.py use: the fixes, not the tests, again.

KEY = "bench-key-Wq4Lp7Xz9Rm2"  # no sk- prefix: masked because it is the key, not its shape


def _round3_paths(root: Path) -> dict[str, str]:
    names = ("foreign", "reproduce", "empty")
    return {n.upper(): str(root / n) for n in names}


def _make_round3_storage(root: Path) -> None:
    """A storage whose frames day 1 is a Parquet file of another schema, one whose only runs are
    in reproduce/ and one with an empty pool/ folder."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from report_pool import make_report_pool
    from test_pool import sample_rows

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


def _grep(where: list[Path], secret: str) -> list[str]:
    """The files under `where` whose bytes (or Parquet rows) hold `secret`."""
    import pyarrow.parquet as pq

    hits = []
    for top in where:
        for p in [top] if top.is_file() else sorted(top.rglob("*")):
            if not p.is_file():
                continue
            data = p.read_bytes()
            if p.suffix == ".parquet":
                data += str(pq.read_table(p).to_pylist()).encode()
            if secret.encode() in data or secret.encode() in data.lower():
                hits.append(str(p))
    return hits


def key_echoed_in_a_day(tmp: Path) -> None:
    """Replies of 200 that echo the key in other places than the tests': nothing under the
    storage, its teacher_cache/ or the Prefect database holds it; nor what the CLI printed."""
    answers = [
        Reply("nails, avoid, 2, {api_key}"),  # the key as the floor
        Reply("x-api-key={api_key}&ok=1"),  # a parse error quoting it
        Reply("crumbs, suck, 1, gray carpet", model="{api_key}"),
        Error(400, "key {api_key} is not allowed to use this model"),
        Reply("Bearer{api_key}, avoid, 1, wooden floor"),
    ]
    ground = [Reply('{"boxes": [[1, 1, 20, 20]], "label": "{api_key}"}')]
    with OpenAIStub(answers, default=Reply(GOOD), ground=ground) as stub:
        argv = ["day", "--day", "1", "--teacher", "openai", "--teacher-base-url", stub.base_url]
        argv += ["--grounder", "vlm", "--grounder-box-format", "pixels", "--gate-threshold", "1"]
        argv += ["--audit-fraction", "0", "--teacher-concurrency", "1", "--storage"]
        argv += [str(tmp / "store")]
        argv += [f"--{k.replace('_', '-')}={v}" for k, v in TINY.items()]
        p = cli(argv, tmp, want=1, limit=300, env={"OPENAI_API_KEY": KEY})
        expect(len(stub.requests) >= 6, f"{len(stub.requests)} requests")
    printed = p.stdout + p.stderr
    expect(KEY not in printed, f"printed the key: {printed[-200:]}", "leak")
    hits = _grep([tmp / "store", tmp / "prefect"], KEY)
    expect(not hits, f"the key in {hits}", "leak")
    expect((tmp / "store" / "teacher_cache").exists(), "nothing was cached")


def _old_layout(root: Path) -> None:
    from test_pool_migrate import _old_storage

    _old_storage(root)


def migrate_both_layouts(tmp: Path) -> None:
    """daily_metrics day 1 in both layouts with other rows, frames day 2 in both with the same
    rows: the one with other rows is left (exit 1), the copy of the same rows goes, nothing of
    the current layout changes."""
    import pyarrow.parquet as pq
    from fixtures.faults import snapshot
    from test_pool import RUN, sample_rows

    from vlmvac.pool import store as store_mod

    root = tmp / "both"
    _old_layout(root)
    cur = (
        root / "pool" / "{t}" / "robot_id=robot-0" / f"run_id={RUN}" / "day={d}" / "part-0.parquet"
    )
    metrics = Path(str(cur).format(t="daily_metrics", d=1))
    rows = sample_rows("daily_metrics", 2, 1)
    store_mod.write_partition(
        metrics, store_mod._with_keys("daily_metrics", "robot-0", RUN, 1, rows)
    )
    old2 = root / "pool" / "frames" / f"run_id={RUN}" / "day=2" / "part-0.parquet"
    same = Path(str(cur).format(t="frames", d=2))
    store_mod.write_partition(
        same, store_mod._with_keys("frames", "robot-0", RUN, 2, pq.read_table(old2))
    )
    before = {k: v for k, v in snapshot(root).items() if "robot_id=" in k}
    p = cli(["migrate", "--storage", str(root)], tmp, want=1)
    after = snapshot(root)
    expect(all(after.get(k) == v for k, v in before.items()), "a current partition changed", "lost")
    old1 = root / "pool" / "daily_metrics" / f"run_id={RUN}" / "day=1" / "part-0.parquet"
    expect(old1.exists(), "the old daily_metrics with other rows was removed", "lost")
    expect(str(metrics) in p.stderr, f"does not name {metrics}: {p.stderr[-300:]}")
    expect(len(p.stderr.strip().splitlines()) == 1, f"not one line: {p.stderr[-300:]}")
    frames = sorted(pq.read_table(same).column("frame_id").to_pylist())
    expect(len(frames) == 3, f"frames day 2 holds {len(frames)} rows, wanted 3", "lost")


def migrate_twice_at_once(tmp: Path) -> None:
    """Two `vlmvac migrate` started together on one old storage: every row once, after both."""
    root = tmp / "old"
    _old_layout(root)
    e = {k: v for k, v in os.environ.items() if k not in ("PREFECT_API_URL", "OPENAI_API_KEY")}
    e.update(PREFECT_HOME=str(tmp / "prefect"), PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "vlmvac_flows.cli", "migrate", "--storage", str(root)]
    procs = [
        subprocess.Popen(
            cmd, cwd=ROOT, env=e, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for _ in range(2)
    ]
    outs = [pr.communicate(timeout=120) for pr in procs]
    for pr, (_, err) in zip(procs, outs):
        expect("Traceback" not in err, err[-300:], "traceback")
        expect(pr.returncode in (0, 1), f"exit {pr.returncode}: {err[-200:]}")
    pool = Pool(root)
    n = pool.read("frames").num_rows, pool.read("daily_metrics").num_rows
    expect(n == (6, 1), f"frames, metrics rows after both: {n}, wanted (6, 1)", "lost")
    expect(not list(root.glob("pool/*/run_id=*")), "an old partition is left")


def no_config_before_work(tmp: Path) -> None:
    """A day whose every request is refused (403), and one whose frames none decode, fail
    before their rows: neither writes runs (its config_json)."""
    from vlmvac.pipeline.day import Day
    from vlmvac.sources import NoFramesDecoded
    from vlmvac.teacher import TeacherUnavailable

    with OpenAIStub(default=Error(403)) as stub:
        c = cfg(tmp, teacher="openai", teacher_base_url=stub.base_url, gate_threshold=1.0)
        c.audit_fraction, c.teacher_breaker = 0.0, 2
        try:
            Day.run(c, 1)
            raise Outcome("silent", "a day against a 403 teacher finished")
        except TeacherUnavailable:
            pass
    expect(not (c.storage / "pool" / "runs").exists(), "runs written by a day that did no work")
    (tmp / "frames").mkdir()
    (tmp / "frames" / "a.jpg").write_bytes(b"\xff\xd8 truncated")
    c = cfg(tmp / "b", source=f"folder:{tmp / 'frames'}", gate_threshold=0.0, audit_fraction=0.0)
    c.teacher, c.teacher_base_url = "openai", "http://127.0.0.1:9/v1"
    try:
        Day.run(c, 1)
        raise Outcome("silent", "a day with no frame decoded finished")
    except NoFramesDecoded:
        pass
    expect(not (c.storage / "pool" / "runs").exists(), "runs written by a day with no frame")


def ctrl_c_in_a_dripping_reply(times: int, grounding: bool = False) -> Callable[[Path], None]:
    """`vlmvac day` whose teacher (or, `grounding`, its VLM grounder) sends its reply one byte
    per 20 s: SIGINT `times` times ends it within 5 s, nothing recorded."""

    def case(tmp: Path) -> None:
        e = {k: v for k, v in os.environ.items() if k not in ("PREFECT_API_URL", "OPENAI_API_KEY")}
        e.update(PREFECT_HOME=str(tmp / "prefect"), PYTHONPATH=str(ROOT))
        drip = Drip('{"boxes": [[1, 1, 9, 9]]}' if grounding else GOOD, interval_s=20.0)
        stubbed = (
            {"default": Reply(GOOD), "ground_default": drip} if grounding else {"default": drip}
        )
        with OpenAIStub(**stubbed) as stub:
            argv = ["day", "--day", "1", "--teacher", "openai", "--teacher-base-url"]
            argv += [stub.base_url, "--gate-threshold", "1", "--audit-fraction", "0"]
            if grounding:
                argv += ["--grounder", "vlm", "--grounder-box-format", "pixels"]
            argv += ["--teacher-timeout-s", "600", "--storage", str(tmp / "store")]
            argv += [f"--{k.replace('_', '-')}={v}" for k, v in TINY.items()]
            # Ctrl-C as a terminal gives it, set in the child (a preexec_fn runs Python in a
            # fork of this process, where Prefect's at-fork handler can crash)
            ctrl_c = (
                "import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler)"
                "; runpy.run_module('vlmvac_flows.cli', run_name='__main__', alter_sys=True)"
            )
            proc = subprocess.Popen(
                [sys.executable, "-c", ctrl_c, *argv],
                cwd=ROOT,
                env=e,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                text=True,
            )
            try:
                t0 = time.monotonic()
                asked = stub.ground_requests if grounding else stub.requests
                while not asked and proc.poll() is None and time.monotonic() - t0 < 240:
                    time.sleep(0.05)
                expect(bool(asked), f"no request to stall in (exit {proc.poll()})")
                time.sleep(1.5)
                sent = time.monotonic()
                for _ in range(times):
                    proc.send_signal(signal.SIGINT)
                    time.sleep(0.3)
                try:
                    proc.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    raise Outcome("hung", "still running 30 s after Ctrl-C") from None
                took = time.monotonic() - sent
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
        err = proc.stderr.read()
        expect(took < 5, f"took {took:.1f} s after Ctrl-C", "hung")
        expect(proc.returncode != 0, "exit 0 after Ctrl-C")
        expect("Traceback" not in err, err[-300:], "traceback")
        done = tmp / "store" / "pool" / "daily_metrics"
        expect(not done.exists(), "the stopped day was recorded")

    return case


def poisoned_grounding(broken: str) -> Callable[[Path], None]:
    """A grounding reply whose number is past float range: those frames fail, the day is not
    done; with the server fixed the re-run finishes it, every row ok once."""

    def case(tmp: Path) -> None:
        from tiny import teacher_cfg

        from vlmvac.pipeline.day import Day
        from vlmvac.pipeline.runs import day_done

        bad = Reply(broken)
        with OpenAIStub(
            default=Reply(GOOD), ground=[bad], ground_default=Reply('{"boxes": [[2, 2, 9, 9]]}')
        ) as stub:
            c = teacher_cfg(tmp, stub.base_url, grounder="vlm", teacher_concurrency=1)
            c.grounder_box_format = "pixels"
            try:
                row = Day.run(c, 1)
            except Exception as e:
                raise Outcome("traceback", f"{type(e).__name__}: {str(e)[:200]}") from None
            expect(row["failed"] == 1 and not day_done(c, 1), f"first run: {row}")
            row = Day.run(c, 1)
            expect(row["failed"] == 0 and day_done(c, 1), f"the fixed server's run: {row}")
        exp = Pool(c.storage).read("experiences").to_pylist()
        expect(len(exp) == 6, f"{len(exp)} experience rows, wanted 6", "lost")

    return case


def reasoning_never_an_answer(tmp: Path) -> None:
    """Replies that are reasoning only (unclosed, closed without an opening, only a closed
    block): never an answer, never a label; a reply after its closed reasoning is one."""
    from vlmvac.teacher import OpenAIVLM, SimulatedGrounder, query_frames

    replies = [
        "<think>\nnails, avoid, 2, wooden floor\nor maybe crumbs",
        "crumbs, suck, 1, gray carpet</think>",
        "<think>nails, avoid, 2, wooden floor</think>",
        "<think>hmm</think>\ncrumbs, suck, 1, gray carpet",
    ]
    with OpenAIStub([Reply(r) for r in replies], default=Reply(GOOD)) as stub:
        vlm = OpenAIVLM(base_url=stub.base_url, api_key="sk-x")
        res = query_frames(frames(4), vlm, SimulatedGrounder(), concurrency=1)
    got = [(str(r.status), getattr(r, "item", None)) for r in res]
    expect(all(r.status != "ok" for r in res[:3]), f"reasoning taken as an answer: {got}")
    expect(res[3].status == "ok", f"the answer after closed reasoning: {got[3]}")


def _trained(tmp: Path) -> Path:
    from vlmvac.pipeline.day import Day

    store = tmp / "store"
    Day.run(RunConfig(storage=store, **{**TINY, "frames_per_day": 4}), 1)
    return store


def full_disk_in(command: str) -> Callable[[Path], None]:
    """export, predict --out or pretrain onto a real full filesystem (a filled tmpfs, as root):
    one line, exit 1, nothing half-written there, and the file that was there before kept."""

    def case(tmp: Path) -> None:
        mnt = tmp / "mnt"
        if not _tmpfs(mnt, "256k"):
            raise Outcome("silent", "cannot mount a tmpfs here (not root): not tried")
        try:
            target = mnt / {"export": "ds", "predict": "drawn", "pretrain": "store"}[command]
            target.mkdir()
            mine = target / ("old.png" if command == "predict" else "notes.txt")
            mine.write_bytes(b"the user's own file")
            _fill(mnt)
            if command == "pretrain":
                argv = ["pretrain", "--storage", str(target)]
            else:
                store = _trained(tmp)
                run = "naive-s0"
                if command == "export":
                    argv = ["export", str(target), "--run", run, "--day", "1"]
                else:
                    (tmp / "imgs").mkdir()
                    for i in range(3):
                        img = np.full((96, 96, 3), 60 * i, np.uint8)
                        cv2.imwrite(str(tmp / "imgs" / f"{i}.png"), img)
                    argv = ["predict", str(tmp / "imgs"), "--run", run, "--day", "1"]
                    argv += ["--out", str(target)]
                argv += ["--storage", str(store)]
            p = cli(argv, tmp, want=1, limit=400)
            expect(len(p.stderr.strip().splitlines()) == 1, f"not one line: {p.stderr[-300:]}")
            expect("no space left" in p.stderr.lower(), f"does not say so: {p.stderr[-200:]}")
            expect(mine.read_bytes() == b"the user's own file", f"{mine.name} was changed", "lost")
            left = [
                q
                for q in mnt.rglob("*")
                if q.is_file() and q not in (mine, mnt / "filler") and not q.name.endswith(".lock")
            ]
            expect(not left, f"left {[str(q.relative_to(mnt)) for q in left][:5]}", "lost")
        finally:
            subprocess.run(["umount", "-l", str(mnt)], capture_output=True)

    return case


def late_server(command: str) -> Callable[[Path], None]:
    """`backfill` or `fleet` (the test runs `day`) with a 1 s startup timeout for the temporary
    server: one line naming the ways out, exit 1."""

    def case(tmp: Path) -> None:
        argv = [command, "--days", "1", "--storage", str(tmp / "store")]
        argv += ["--methods", "naive"] if command == "backfill" else ["--robots", "2"]
        argv += [f"--{k.replace('_', '-')}={v}" for k, v in TINY.items() if k != "method"]
        late = {"PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS": "1"}
        err = cli(argv, tmp, want=1, limit=300, env=late).stderr.strip()
        expect(len(err.splitlines()) == 1, f"not one line: {err[-300:]}")
        expect("did not answer within 1 s" in err and "PREFECT_API_URL" in err, err[-300:])

    return case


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


def issue32_cases(tmp_root: Path) -> Cases:
    """Issue 32's classes at run time: echoed keys, migrate, runs before work, Ctrl-C, poisoned
    grounding replies, reasoning, full disks, a late server."""
    return [
        ("200 replies echo the key: storage, cache, Prefect DB", key_echoed_in_a_day, 400),
        ("migrate: both layouts, other rows and the same", migrate_both_layouts, 120),
        ("migrate twice at once", migrate_twice_at_once, 180),
        ("a day failing before work writes no runs row", no_config_before_work, 300),
        ("Ctrl-C once in a dripping reply", ctrl_c_in_a_dripping_reply(1), 300),
        ("Ctrl-C twice in a dripping reply", ctrl_c_in_a_dripping_reply(2), 300),
        ("Ctrl-C in a dripping grounding reply", ctrl_c_in_a_dripping_reply(1, True), 300),
        ("grounding 1e999, then fixed", poisoned_grounding('{"boxes": [[2, 2, 1e999, 9]]}'), 200),
        (
            "grounding 500-digit negative, then fixed",
            poisoned_grounding('{"boxes": [[-' + "9" * 500 + ", 2, 9, 9]]}"),
            200,
        ),
        (
            "grounding 400-digit decimal, then fixed",
            poisoned_grounding('[{"bbox": [1, 1, ' + "7" * 400 + ".5, 8]}]"),
            200,
        ),
        ("reasoning is never an answer", reasoning_never_an_answer, 60),
        ("real full disk: export", full_disk_in("export"), 400),
        ("real full disk: predict --out", full_disk_in("predict"), 400),
        ("real full disk: pretrain", full_disk_in("pretrain"), 500),
        ("late temporary server in backfill (1 s)", late_server("backfill"), 300),
        ("late temporary server in fleet (1 s)", late_server("fleet"), 300),
        ("report on a terminal of 80", tables_fit(["report", "--no-plots"], 80), 150),
        ("report on a terminal of 64", tables_fit(["report", "--no-plots"], 64), 150),
        (
            "sql of every column on a terminal of 80",
            tables_fit(["sql", "SELECT * FROM daily_metrics LIMIT 3"], 80),
            150,
        ),
        (
            "sql of a long value on a terminal of 80",
            tables_fit(["sql", "SELECT repeat('ab', 70) AS long, 1 AS n"], 80),
            150,
        ),
        (
            "sql of a too wide first column and another on a terminal of 72",
            tables_fit(["sql", "SELECT repeat('r-', 50) AS id, repeat('x', 90) AS note"], 72),
            150,
        ),
    ]


SECTIONS += [issue32_command_lines, issue32_cases]


def run_case(fn: Callable[[Path], None], tmp: Path, limit: float) -> tuple[str, str]:
    """(verdict, why) of one case, run in a daemon thread so a hang cannot stop the bench."""
    box: list[tuple[str, str]] = []

    def target() -> None:
        try:
            fn(tmp)
            box.append(("clean", ""))
        except Outcome as o:
            box.append((o.kind, str(o)))
        except Exception as e:
            box.append(("traceback", f"{type(e).__name__}: {str(e)[:200]}"))

    t = threading.Thread(target=target, daemon=True)
    t.start()
    t.join(limit)
    return box[0] if box else ("hung", f"still running after {limit:g} s")


def main() -> int:
    if sys.argv[1:] == ["--batch"]:
        return _batch_main()
    counts = dict.fromkeys(("tried", "clean", "traceback", "silent", "lost", "hung", "leak"), 0)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="vlmvac-faults-") as d:
        root = Path(d)
        for i, (name, fn, limit) in enumerate(cases(root, sys.argv[1:])):
            tmp = root / f"case-{i}"
            tmp.mkdir()
            verdict, why = run_case(fn, tmp, limit)
            counts["tried"] += 1
            counts[verdict] += 1
            print(f"{verdict:9s} {name}" + (f": {why}" if why else ""), flush=True)
    print(f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    print(json.dumps(counts))
    return 0 if counts["clean"] == counts["tried"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
