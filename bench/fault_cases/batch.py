"""The batch of command lines: bad values, missing drivers, damaged pools and escaped output,
all run through `main()` by one subprocess (`bench/faults.py --batch`).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

from fault_cases.common import (
    ROOT,
    TINY,
    Cases,
    Outcome,
    expect,
)
from fixtures.faults import BAD_COMMAND_LINES, bad_argv, link_loop, truncate

from vlmvac.config import RunConfig
from vlmvac.pool import Pool

# ---------------------------------------------------------------- the batch of command lines

NASTY = "nail\x00\x1b[31mred\x1b[0m\x07\x9b2J"


def _batch_paths(root: Path) -> dict[str, str]:
    """Where the batch's storages go (made by `_make_batch_storage` when the batch runs)."""
    names = ("damaged", "nasty", "trained", "junk")
    return {n.upper(): str(root / n) for n in names} | {"RUN": "naive-s0"}


def _make_batch_storage(paths: dict[str, str]) -> None:
    """A storage with a damaged partition, one with a stored answer holding control characters,
    one with a finished tiny day to predict from, and a folder of unreadable images."""
    from pool_rows import sample_rows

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


def batch_main() -> int:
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
        [sys.executable, str(ROOT / "bench" / "faults.py"), "--batch"],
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


def command_lines(tmp_root: Path) -> Cases:
    """Bad values, missing drivers, damaged pools, escaped output: one subprocess for them all."""
    root = tmp_root / "batch-root"
    root.mkdir()
    jobs = _batch_jobs(root)
    return [
        (job["name"], batch_case(root, jobs, i), 60 + 20 * len(jobs) if i == 0 else 60)
        for i, job in enumerate(jobs)
    ]
