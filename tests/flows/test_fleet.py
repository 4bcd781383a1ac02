"""`vlmvac fleet` on Dask: every (robot, day) once, a re-run adds nothing, a killed run resumes."""

import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
from tiny import CLI_TINY as TINY_ARGS

from vlmvac.pipeline.runs import fleet_runs
from vlmvac.pool import Pool
from vlmvac.sources.world import home_for
from vlmvac.storage import location

ROOT = Path(__file__).resolve().parents[2]
CLI_TINY = [*TINY_ARGS, "--no-plots"]


@pytest.fixture
def fleet_storage(request, tmp_path) -> str:
    """The fleet's storage root: a local folder, or (parametrized "s3") a fresh prefix on moto's
    S3 server. Each test runs where it says most; the CI budget has no room for both."""
    if getattr(request, "param", "local") == "s3":
        return request.getfixturevalue("s3_storage")
    return str(tmp_path / "fleet")


def _parts(storage: str, table: str) -> list:
    """The partition files of `table` under any storage root."""
    return list(
        (location(storage) / "pool" / table).glob("robot_id=*/run_id=*/day=*/part-0.parquet")
    )


def _counts(storage: str) -> Counter:
    rows = Pool(storage).read("daily_metrics").to_pylist()
    return Counter((r["run_id"], r["day"]) for r in rows)


def _fleet(storage: str, robots: int, days: int, *extra: str) -> list[str]:
    args = ["fleet", "--robots", str(robots), "--days", str(days), *extra, *CLI_TINY]
    return [*args, "--storage", storage]


def _expected(storage: str, robots: int, days: int) -> dict:
    runs = fleet_runs({"storage": storage}, robots, ["replay"])
    return {(r.run_id, d): 1 for r in runs for d in range(1, days + 1)}


@pytest.mark.slow
@pytest.mark.usefixtures("prefect_harness")
def test_fleet_runs_every_robot_day_once(fleet_storage):
    from conftest import server_artifacts
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import (
        FlowRunFilter,
        FlowRunFilterName,
        TaskRunFilter,
        TaskRunFilterFlowRunId,
    )

    from flows.cli import main

    assert main([*_fleet(fleet_storage, 3, 2, "--workers", "2")]) == 0
    want = _expected(fleet_storage, 3, 2)
    assert dict(_counts(fleet_storage)) == want
    assert {run for run, _ in want} == {"replay-s0", "robot-1-replay-s0", "robot-2-replay-s0"}
    for r in Pool(fleet_storage).read("daily_metrics").to_pylist():
        robot = "robot-0" if r["run_id"] == "replay-s0" else r["run_id"].rsplit("-", 2)[0]
        assert r["room"] == home_for(robot, 0).room_for_day(r["day"])  # each robot's own home
    frames = Pool(fleet_storage).read("frames").to_pylist()
    assert Counter((f["run_id"], f["day"]) for f in frames) == {k: 14 for k in want}

    with get_client(sync_client=True) as client:  # filtered: the session shares one server
        named = FlowRunFilter(name=FlowRunFilterName(any_=["fleet-3r-2d"]))
        fleet = max(client.read_flow_runs(flow_run_filter=named), key=lambda f: f.created)
        of_it = TaskRunFilter(flow_run_id=TaskRunFilterFlowRunId(any_=[fleet.id]))
        tasks = {t.name: t for t in client.read_task_runs(task_run_filter=of_it)}
    wanted = [f"{run}-day-{day}-{kind}" for run, day in want for kind in ("metrics", "report")]
    wanted += ["fleet-3r-2d-progress", "fleet-3r-2d-table-one"]
    keys = {a.key for a in server_artifacts(keys=wanted)}
    assert fleet.state.is_completed()
    for run, day in want:  # each day's task ran on a Dask worker, against the same server
        assert tasks[f"{run}-day-{day}"].state.is_completed()
        assert f"{run}-day-{day}-metrics" in keys and f"{run}-day-{day}-report" in keys
    assert {"fleet-3r-2d-progress", "fleet-3r-2d-table-one"} <= keys

    assert main([*_fleet(fleet_storage, 3, 2, "--workers", "2")]) == 0  # all done: nothing added
    assert dict(_counts(fleet_storage)) == want


@pytest.mark.slow
@pytest.mark.parametrize("fleet_storage", ["s3"], indirect=True)
def test_killed_fleet_resumes_without_duplicates_or_losses(
    fleet_storage, tmp_path, monkeypatch, capsys
):
    """A fleet on S3, SIGKILLed mid-way, resumes: every robot-day once, each day's frames once;
    the CLI's own temporary server, as a user's run has. It writes nothing where it runs, `sql`
    sees every robot-day, and a re-run of the finished fleet adds nothing."""
    from flows.cli import main

    here = tmp_path / "cwd"  # where a stray ./storage would appear
    here.mkdir()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("PREFECT_API_URL", None)
    cmd = [sys.executable, "-m", "flows.cli", *_fleet(fleet_storage, 2, 2, "--workers", "2")]
    proc = subprocess.Popen(
        cmd, cwd=here, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if _parts(fleet_storage, "daily_metrics"):
            break
        time.sleep(0.2)
    assert proc.poll() is None, proc.stdout.read().decode()[-3000:]
    proc.send_signal(signal.SIGKILL)  # mid-fleet: some days done, others half-way
    proc.wait()
    proc.stdout.close()
    done = _counts(fleet_storage)
    assert 1 <= sum(done.values()) < 4 and max(done.values()) == 1
    _wait_reaped(proc.pid)  # the killed command's Dask workers and server, by its watchdog

    again = subprocess.run(cmd, cwd=here, env=env, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    want = _expected(fleet_storage, 2, 2)
    assert dict(_counts(fleet_storage)) == want
    frames = Pool(fleet_storage).read("frames").to_pylist()
    assert Counter((f["run_id"], f["day"]) for f in frames) == {k: 14 for k in want}
    assert len({f["frame_id"] for f in frames}) == len(frames)
    assert f"{sum(want.values()) - sum(done.values())} day(s) ran" in again.stdout
    assert list(here.iterdir()) == []

    monkeypatch.chdir(here)
    capsys.readouterr()
    sql = "SELECT robot_id, count(*) AS days FROM daily_metrics GROUP BY 1 ORDER BY 1"
    assert main(["sql", sql, "--storage", fleet_storage, "--format", "csv"]) == 0
    out = capsys.readouterr().out.split()
    assert out == ["robot_id,days"] + [f"robot-{r},2" for r in range(2)]
    assert main(cmd[3:]) == 0  # all done: nothing added
    assert dict(_counts(fleet_storage)) == want
    assert list(here.iterdir()) == []


def _wait_reaped(pid: int, deadline_s: float = 30) -> None:
    """Wait until no process carries the reaper's marker of command `pid` (flows/reaper.py)."""
    from flows.reaper import ENV

    needle, end = f"{ENV}={pid}-".encode(), time.monotonic() + deadline_s
    while time.monotonic() < end:
        left = []
        for other in filter(str.isdigit, os.listdir("/proc")):
            try:
                env = Path(f"/proc/{other}/environ").read_bytes().split(b"\0")
            except OSError:
                continue
            left += [other for v in env if v.startswith(needle)]
        if not left:
            return
        time.sleep(0.2)
    raise AssertionError(f"processes of the killed command {pid} outlived it: {left}")


def _dask_workers(parent: int) -> list[int]:
    """The Dask worker processes a command started (spawned children of it)."""
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            ppid = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
            spawned = "spawn_main" in Path(f"/proc/{pid}/cmdline").read_text()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == parent and spawned:
            found.append(int(pid))
    return found


@pytest.mark.slow
def test_a_killed_dask_worker_is_replaced_and_its_day_run_once(prefect_server, tmp_path):
    fleet_storage = str(tmp_path / "fleet")
    # the session's server (the killed-fleet test covers the CLI's own temporary one)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PREFECT_API_URL": f"{prefect_server}/api"}
    cmd = [sys.executable, "-m", "flows.cli", *_fleet(fleet_storage, 2, 2, "--workers", "2")]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if _parts(fleet_storage, "frames"):  # a day half-way: frames, no metrics
            break
        time.sleep(0.05)
    workers = _dask_workers(proc.pid)
    assert proc.poll() is None and len(workers) == 2
    os.kill(workers[0], signal.SIGKILL)
    out = proc.communicate(timeout=600)[0].decode()
    assert proc.returncode == 0, out[-3000:]
    want = _expected(fleet_storage, 2, 2)
    assert dict(_counts(fleet_storage)) == want
    rows = Pool(fleet_storage).read("frames").to_pylist()
    assert Counter((f["run_id"], f["day"]) for f in rows) == {k: 14 for k in want}


@pytest.fixture
def dask_cluster(tmp_path):
    """A real `dask scheduler` and one `dask worker` process on loopback: its address."""
    from conftest import free_port, stop_process
    from distributed import Client

    dask = str(Path(sys.executable).with_name("dask"))
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    addr = f"tcp://127.0.0.1:{free_port()}"
    log = open(tmp_path / "dask.log", "w")  # noqa: SIM115 (closed below)
    procs = [
        subprocess.Popen(
            [dask, "scheduler", "--host", "127.0.0.1", "--port", addr.rsplit(":", 1)[1],
             "--no-dashboard"],
            env=env, stdout=log, stderr=subprocess.STDOUT,
        )
    ]  # fmt: skip
    procs.append(
        subprocess.Popen(
            [dask, "worker", addr, "--nthreads", "1", "--nworkers", "1", "--no-dashboard"],
            env=env, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
        )
    )  # fmt: skip
    try:
        with Client(addr, timeout=60) as client:
            client.wait_for_workers(1, timeout=60)
        yield addr
    finally:
        for p in reversed(procs):
            stop_process(p)
        log.close()


@pytest.mark.slow
@pytest.mark.usefixtures("prefect_harness")
def test_a_fleet_runs_on_an_existing_dask_scheduler(dask_cluster, tmp_path):
    """--dask-address: the days run on a separate scheduler's worker process, not in a cluster
    of the CLI's own."""
    from distributed import Client

    from flows.cli import main

    storage = str(tmp_path / "fleet")
    assert main([*_fleet(storage, 2, 1, "--dask-address", dask_cluster)]) == 0
    assert dict(_counts(storage)) == _expected(storage, 2, 1)
    with Client(dask_cluster, timeout=30) as client:
        ran = client.run_on_scheduler(lambda dask_scheduler: list(dask_scheduler.task_prefixes))
    assert "chain_day" in ran  # the days went through that scheduler (its only worker ran them)


@pytest.mark.slow
@pytest.mark.parametrize(
    "extra, message",
    [
        (["--robots", "0"], "argument --robots: must be >= 1 and <= 1000, got 0"),
        (["--robots", "2", "--workers", "0"], "argument --workers: must be >= 1 and <= 256, got 0"),
        (["--robots", "2", "--dask-address", "localhost"], "is not a Dask scheduler address"),
        (["--robots", "2", "--dask-address", "tcp://127.0.0.1:1"], "no Dask scheduler answers"),
        (["--robots", "2", "--methods", "replya"], "unknown method(s) replya"),
        (["--robots", "2", "--workers", "3", "--dask-address", "tcp://h:1"], "not allowed with"),
    ],
)
def test_fleet_typos_are_one_line_and_exit_2(tmp_path, capsys, extra, message):
    from flows.cli import main

    with pytest.raises(SystemExit) as e:
        main(["fleet", "--days", "2", *extra, "--storage", str(tmp_path)])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
