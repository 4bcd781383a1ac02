"""`vlmvac deploy` onto a process work pool of a real `prefect server start`, a worker running two
robots' nights, and the fleet-wide teacher limit (a Prefect global concurrency limit)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import free_port, prefect_api, stop_process

from flows.cli import main

REPO = Path(__file__).resolve().parents[2]
TINY_ARGS = [
    "--base", "scratch", "--frames-per-day", "6", "--image-size", "96", "--epochs", "1",
    "--max-train-seconds", "2", "--embedder", "tfidf", "--threads", "1", "--holdout-frames", "0",
]  # fmt: skip


def _one_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    return lines[0]


def test_deploy_without_a_server_is_one_line(tmp_path, capsys, monkeypatch):
    from prefect.settings import PREFECT_API_URL, temporary_settings

    monkeypatch.delenv("PREFECT_API_URL", raising=False)
    with temporary_settings(restore_defaults={PREFECT_API_URL}):
        assert main(["deploy", "--pool", "p", "--storage", str(tmp_path)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "PREFECT_API_URL is not set" in line and "prefect server start" in line
    url = f"http://127.0.0.1:{free_port()}/api"  # nothing listens there
    with temporary_settings({PREFECT_API_URL: url}):
        assert main(["deploy", "--pool", "p", "--storage", str(tmp_path)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert f"no Prefect server answers at PREFECT_API_URL={url}" in line


def test_deploy_refuses_robots_with_a_robot_id(tmp_path, capsys):
    args = ["deploy", "--pool", "p", "--robots", "2", "--robot-id", "vac-7"]
    with pytest.raises(SystemExit) as e:
        main([*args, "--storage", str(tmp_path)])
    assert e.value.code == 2
    assert "--robots: not with --robot-id" in _one_line(capsys.readouterr().err)


@pytest.fixture
def worker(prefect_server, tmp_path):
    """Start `prefect worker start --pool test-pool` (call it once the pool exists); stopped at
    the end. It imports this checkout's code: `vlmvac_flows` is linked to ./flows."""
    shim = tmp_path / "shim"
    shim.mkdir()
    (shim / "vlmvac_flows").symlink_to(REPO / "flows", target_is_directory=True)
    env = {
        **os.environ,
        "PREFECT_API_URL": f"{prefect_server}/api",
        "PREFECT_HOME": str(tmp_path / "worker-home"),
        "PYTHONPATH": os.pathsep.join([str(shim), str(REPO), os.environ.get("PYTHONPATH", "")]),
        "PREFECT_WORKER_QUERY_SECONDS": "1",
        "OMP_NUM_THREADS": "1",
    }
    log = open(tmp_path / "worker.log", "wb")  # noqa: SIM115  (closed below)
    procs = []

    def start() -> None:
        cmd = [sys.executable, "-m", "prefect", "worker", "start", "--pool", "test-pool"]
        procs.append(subprocess.Popen(cmd, env=env, stdout=log, stderr=log))

    try:
        yield start, tmp_path / "worker.log"
    finally:
        for proc in procs:
            # the test has seen the nights it needs: a worker that takes its SIGTERM slowly
            # (30 s here) is killed after 5
            stop_process(proc, timeout_s=5)
        log.close()


@pytest.mark.slow
def test_a_worker_runs_each_robots_night(prefect_server, worker, tmp_path, capsys):
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import LogFilter, LogFilterTextSearch
    from prefect.deployments import run_deployment

    from flows.throttle import TEACHER_LIMIT
    from vlmvac.pool import Pool

    storage = tmp_path / "storage"
    args = ["deploy", "--pool", "test-pool", "--robots", "2", "--teacher-fleet-limit", "2"]
    args += ["--last-day", "5"]
    tiny = [*TINY_ARGS[2:], "--base", "pretrained", "--pretrain-frames", "8"]
    tiny += ["--pretrain-epochs", "1"]
    with prefect_api(prefect_server):
        assert main([*args, "--storage", str(storage), *tiny]) == 0
        out = capsys.readouterr().out
        assert "work pool test-pool (process) created" in out
        # the base is built once, by deploy, into the storage the workers read
        (base,) = (storage / "base").glob("base-*.pt")
        assert f"pretrained base: {base}" in out
        assert "prefect worker start --pool test-pool" in out
        start_worker, log = worker
        start_worker()
        with get_client(sync_client=True) as client:
            pool = client.read_work_pool("test-pool")
            assert pool.type == "process"
            assert client.read_global_concurrency_limit_by_name(TEACHER_LIMIT).limit == 2
            runs = {}
            for robot in ("robot-0", "robot-1"):
                d = client.read_deployment_by_name(f"nightly/{robot}")
                assert d.entrypoint == "vlmvac_flows.day.nightly" and d.work_pool_name == pool.name
                assert robot in d.tags and "vlmvac-nightly" in d.tags
                assert d.parameters["config"]["robot_id"] == robot
                assert d.parameters["last_day"] == 5
                assert "config" in d.parameter_openapi_schema["properties"]  # the UI's form
                runs[robot] = run_deployment(f"nightly/{robot}", timeout=0).id
            deadline = time.monotonic() + 240
            states = {}
            while time.monotonic() < deadline:
                states = {r: client.read_flow_run(i).state for r, i in runs.items()}
                if all(s is not None and s.is_final() for s in states.values()):
                    break
                time.sleep(2)
        # the worker ran this checkout's flows: each night's teacher requests took fleet slots
        said = "each teacher request holds a slot of the global concurrency limit vlmvac-teacher"
        for _ in range(30):  # a finished run's last logs may still be on their way
            with get_client(sync_client=True) as client:
                found = client.read_logs(LogFilter(text=LogFilterTextSearch(query=f'"{said}"')))
            logs = [g.message for g in found if said in g.message]
            if len(logs) >= 2:
                break
            time.sleep(1)
    tail = log.read_text(errors="replace")[-3000:]
    assert {r: s.type.value for r, s in states.items()} == {
        "robot-0": "COMPLETED",
        "robot-1": "COMPLETED",
    }, tail
    assert sorted(m.split(":")[0] for m in logs) == ["replay-s0 day 1", "robot-1-replay-s0 day 1"]
    metrics = Pool(storage).read("daily_metrics").to_pylist()
    assert sorted((m["run_id"], m["day"]) for m in metrics) == [
        ("replay-s0", 1),
        ("robot-1-replay-s0", 1),
    ]


class _SlowTeacher:
    """Answers like the simulated VLM after a pause, counting requests in flight at once and
    reading the fleet limit's taken slots while it answers."""

    name = "slow"

    def __init__(self):
        from vlmvac.teacher import SimulatedVLM

        self.inner = SimulatedVLM(error_rate=0.0)
        self.active = self.max_active = 0
        self.slots: list[int] = []
        self.lock = threading.Lock()

    def ask(self, frame):
        with self.lock:
            self.active += 1
            self.max_active = max(self.max_active, self.active)
        try:
            if self.slots is not None:
                from prefect.client.orchestration import get_client

                from flows.throttle import TEACHER_LIMIT

                with get_client(sync_client=True) as client:
                    gcl = client.read_global_concurrency_limit_by_name(TEACHER_LIMIT)
                self.slots.append(gcl.active_slots)
            time.sleep(0.1)
            return self.inner.ask(frame)
        finally:
            with self.lock:
                self.active -= 1


@pytest.mark.slow
def test_the_fleet_limit_holds_teacher_requests_to_its_slots(prefect_server, tmp_path):
    from prefect.client.orchestration import get_client
    from tiny import tiny_config

    from flows.throttle import TEACHER_LIMIT, ensure_teacher_limit, teacher_throttle
    from vlmvac.sources.world import make_frames, room_for_day
    from vlmvac.teacher import SimulatedGrounder, query_frames, throttled

    frames = make_frames(0, room_for_day(1), 8, 64)
    free = _SlowTeacher()
    free.slots = None
    query_frames(frames, free, SimulatedGrounder(), concurrency=4)
    assert free.max_active > 1  # without a limit, requests overlap

    cfg = tiny_config(tmp_path, teacher_fleet_limit=1)
    with prefect_api(prefect_server):
        ensure_teacher_limit(1, update=True)  # another test may have made it with more slots
        slow = _SlowTeacher()
        teacher = throttled(slow, teacher_throttle(cfg))
        res = query_frames(frames, teacher, SimulatedGrounder(), concurrency=4)
        with get_client(sync_client=True) as client:
            gcl = client.read_global_concurrency_limit_by_name(TEACHER_LIMIT)
    assert [r.status for r in res] == ["ok"] * len(frames)
    assert slow.max_active == 1
    assert slow.slots == [1] * len(frames)  # each request held the limit's one slot
    assert gcl.limit == 1 and gcl.active_slots == 0  # and gave it back
    assert teacher_throttle(tiny_config(tmp_path)) is None  # no fleet limit: no throttle
