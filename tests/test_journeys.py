"""The README's journeys as a user runs them: `vlmvac ...` in a subprocess, tiny settings, the
real servers the README uses (`prefect server start`, an OpenAI-compatible endpoint on loopback).

Each test here is named in the journeys table of docs/journeys.md; tests/test_readme.py checks
that every command of the README and docs/ has a row there and that the test it names runs it.
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import stop_process
from openai_stub import OpenAIStub, Reply

from vlmvac.config import RunConfig
from vlmvac.pool import Pool

ROOT = Path(__file__).resolve().parents[1]
# the smallest day that still runs every step
TINY = ["--frames-per-day", "8", "--image-size", "64", "--epochs", "1", "--embedder", "tfidf"]
TINY += ["--base", "scratch", "--holdout-frames", "0", "--energy-idle-s", "0", "--threads", "1"]


def vlmvac(
    *args: str, env: dict | None = None, timeout: float = 600
) -> subprocess.CompletedProcess:
    """`vlmvac ARGS` as a user types it, from the venv's console script."""
    exe = Path(sys.executable).with_name("vlmvac")
    return subprocess.run(
        [str(exe), *args],
        env={**os.environ, **(env or {})},
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )


def _days(storage: Path) -> set[tuple[str, int]]:
    """The (run, day) pairs with a daily_metrics row."""
    if not (storage / "pool" / "daily_metrics").is_dir():
        return set()
    try:
        rows = Pool(storage).read("daily_metrics").to_pylist()
    except Exception:  # a partition being written this moment: read again next poll
        return set()
    return {(r["run_id"], r["day"]) for r in rows}


def _wait_for(storage: Path, want: set, deadline_s: float, proc: subprocess.Popen) -> float:
    """Seconds until every (run, day) of `want` has a metrics row; fails at the deadline."""
    t0 = time.monotonic()
    while not want <= _days(storage):
        if proc.poll() is not None:
            pytest.fail(f"the served process exited ({proc.returncode})")
        if time.monotonic() - t0 > deadline_s:
            pytest.fail(f"not recorded within {deadline_s:.0f} s: {want - _days(storage)}")
        time.sleep(2)
    return time.monotonic() - t0


@pytest.mark.slow
def test_serve_fires_nights_on_a_real_server(prefect_server, tmp_path):
    """`vlmvac serve --cron "* * * * * */15"` (every 15 s: cron's optional seconds field) records
    day 1 within 3 minutes and day 2 after it, and `prefect deployment run` with an edited config
    (the UI form's path) runs that config."""
    storage = tmp_path / "served"
    env = {
        **os.environ,
        "PREFECT_API_URL": f"{prefect_server}/api",
        "PREFECT_RUNNER_POLL_FREQUENCY": "2",
    }
    log = open(tmp_path / "serve.log", "w")  # noqa: SIM115  (closed below)
    exe = Path(sys.executable).with_name("vlmvac")
    cmd = [str(exe), "serve", "--cron", "* * * * * */15", "--name", "journey", *TINY]
    proc = subprocess.Popen([*cmd, "--storage", str(storage)], env=env, stdout=log, stderr=log)
    try:
        edited = RunConfig.from_dict(
            {"storage": str(storage), "frames_per_day": 6, "image_size": 64, "epochs": 1}
            | {"embedder": "tfidf", "base": "scratch", "holdout_frames": 0, "threads": 1}
            | {"energy_idle_s": 0.0, "run_id": "edited"}
        ).to_dict()
        params = json.dumps({"config": edited})
        prefect = [sys.executable, "-m", "prefect", "deployment", "run", "nightly/journey"]
        for _ in range(60):  # the deployment exists once serve has registered it
            ran = subprocess.run(
                [*prefect, "--params", params], env=env, capture_output=True, text=True
            )
            if ran.returncode == 0:
                break
            time.sleep(2)
        assert ran.returncode == 0, ran.stdout + ran.stderr
        _wait_for(storage, {("edited", 1)}, 180, proc)
        first = _wait_for(storage, {("replay-s0", 1)}, 180, proc)
        _wait_for(storage, {("replay-s0", 2)}, 150, proc)
    finally:
        stop_process(proc)
        log.close()
    out = (tmp_path / "serve.log").read_text()
    assert "Validation of flow parameters failed" not in out, out[-3000:]
    rows = Pool(storage).read("daily_metrics").to_pylist()
    frames = {r["run_id"]: r["frames"] for r in rows}
    assert frames == {"edited": 6, "replay-s0": 8}  # each run on its own config
    assert first < 180


@pytest.mark.slow
def test_a_fleet_keeps_its_teacher_limit(prefect_server, tmp_path):
    """`vlmvac fleet --workers 2 --teacher-fleet-limit 1` against an OpenAI-compatible endpoint
    never has more than one request in flight; without the limit it has more."""
    env = {"PREFECT_API_URL": f"{prefect_server}/api", "OPENAI_API_KEY": "sk-test"}
    args = ["fleet", "--robots", "2", "--days", "1", "--workers", "2", "--teacher", "openai"]
    args += ["--grounder", "simulated", "--teacher-concurrency", "4", *TINY, "--no-plots"]
    peaks = {}
    for limit in ("1", "0"):
        with OpenAIStub(default=Reply("crumbs, suck, 1, gray carpet"), latency_s=0.4) as stub:
            storage = tmp_path / f"limit-{limit}"
            url = ["--teacher-base-url", stub.base_url, "--storage", str(storage)]
            ran = vlmvac(*args, "--teacher-fleet-limit", limit, *url, env=env)
            assert ran.returncode == 0, ran.stdout[-2000:] + ran.stderr[-3000:]
            peaks[limit] = stub.max_in_flight
            assert len(stub.requests) == 16  # 2 robots x 8 frames, each asked once
    assert peaks["1"] == 1
    assert peaks["0"] > 1


@pytest.mark.slow
def test_pretrain_builds_the_base_once_then_shows_it(tmp_path):
    """`vlmvac pretrain` builds and caches the base, with its one-off cost; again, it shows it."""
    tiny = ["--pretrain-frames", "12", "--pretrain-epochs", "1", "--image-size", "64"]
    first = vlmvac("pretrain", *tiny, "--storage", str(tmp_path))
    assert first.returncode == 0, first.stderr[-3000:]
    (base,) = (tmp_path / "base").glob("base-*.pt")
    again = vlmvac("pretrain", *tiny, "--storage", str(tmp_path))
    assert again.returncode == 0, again.stderr[-3000:]
    assert base.name in again.stdout + again.stderr
    assert base.stat().st_mtime_ns == next((tmp_path / "base").glob("base-*.pt")).stat().st_mtime_ns


@pytest.mark.slow
def test_the_ablations_bench_runs_one_ablation(prefect_server, tmp_path):
    """`python bench/ablations.py` with one ablation and a tiny backfill after `--`."""
    tiny = ["--days", "1", "--frames-per-day", "6", "--image-size", "64", "--epochs", "1"]
    tiny += ["--embedder", "tfidf", "--holdout-frames", "0", "--energy-idle-s", "0"]
    tiny += ["--pretrain-frames", "12", "--pretrain-epochs", "1", "--workers", "1"]
    cmd = [sys.executable, "bench/ablations.py", "--only", "gate-none", "--storage", str(tmp_path)]
    env = {**os.environ, "PREFECT_API_URL": f"{prefect_server}/api"}  # no temporary server a run
    ran = subprocess.run(
        [*cmd, "--", *tiny], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600
    )
    assert ran.returncode == 0, ran.stderr[-3000:]
    line = json.loads(ran.stdout.strip().splitlines()[-1])
    assert line["ablation"] == "gate-none" and set(line["methods"]) == {"replay", "naive"}


@pytest.mark.slow
def test_a_day_asks_an_openai_compatible_endpoint(prefect_server, tmp_path):
    """`vlmvac day --day 1 --teacher openai --teacher-base-url URL` (a local server, no key)."""
    env = {"PREFECT_API_URL": f"{prefect_server}/api"}
    with OpenAIStub(default=Reply("crumbs, suck, 1, gray carpet")) as stub:
        url = ["--teacher-base-url", stub.base_url, "--grounder", "simulated"]
        ran = vlmvac("day", "--day", "1", "--teacher", "openai", *url, *TINY, "--storage",
                     str(tmp_path), env=env)  # fmt: skip
    assert ran.returncode == 0, ran.stderr[-3000:]
    assert len(stub.requests) == 8  # every frame asked (the scratch student is unsure of all)
    rows = Pool(tmp_path).read("experiences").to_pylist()
    assert [r["item"] for r in rows] == ["crumbs"] * 8
