"""Issue 32's fresh round, its cases: echoed keys, migrate, Ctrl-C, poisoned grounding, full
disks, late servers, tables that fit.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
from fault_cases.common import (
    GOOD,
    ROOT,
    TINY,
    Cases,
    Outcome,
    cfg,
    cli,
    expect,
    frames,
)
from fault_cases.days import _fill, _tmpfs
from fault_cases.round3_cli import KEY, tables_fit
from openai_stub import Drip, Error, OpenAIStub, Reply

from vlmvac.config import RunConfig
from vlmvac.pool import Pool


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
    from pool_rows import old_storage

    old_storage(root)


def migrate_both_layouts(tmp: Path) -> None:
    """daily_metrics day 1 in both layouts with other rows, frames day 2 in both with the same
    rows: the one with other rows is left (exit 1), the copy of the same rows goes, nothing of
    the current layout changes."""
    import pyarrow.parquet as pq
    from fixtures.faults import snapshot
    from pool_rows import RUN, sample_rows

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
    c = cfg(
        tmp / "b",
        source=f"folder:{tmp / 'frames'}",
        gate_threshold=0.0,
        audit_fraction=0.0,
        teacher="openai",
        teacher_base_url="http://127.0.0.1:9/v1",
    )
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
            c = teacher_cfg(
                tmp,
                stub.base_url,
                grounder="vlm",
                teacher_concurrency=1,
                grounder_box_format="pixels",
            )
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
