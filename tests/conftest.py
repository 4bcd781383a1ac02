"""Shared test setup: offline, quiet, thread-limited, Prefect state in a temp dir."""

import contextlib
import os
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

# Before anything imports prefect or torch; `flows` sets the rest of the offline environment.
os.environ["PREFECT_HOME"] = tempfile.mkdtemp(prefix="vlmvac-prefect-")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest  # noqa: E402

import flows  # noqa: E402, F401

pytest_plugins = ["fixtures.faults"]


# Each test may start a Prefect server, Dask workers or a CLI subprocess of its own: past 4
# workers a machine runs out of memory before it runs out of cores.
MAX_WORKERS = 4


def pytest_xdist_auto_num_workers(config) -> int:
    """`-n auto`'s workers: this machine's cores (those this process may use), at most 4; none
    (one process) for a run of named test files, which starting workers would only slow."""
    if config.args and all(not Path(a.split("::")[0]).is_dir() for a in config.args):
        return 0
    from vlmvac.student.cores import cpu_cores

    return max(1, min(MAX_WORKERS, cpu_cores()))


def pytest_unconfigure(config) -> None:
    """Stop the temporary Prefect servers in-process CLI calls left running, while their logger
    still has a console: at exit each logs its stop to pytest's closed capture (a traceback)."""
    with contextlib.suppress(Exception):
        from prefect.server.api.server import SubprocessASGIServer

        for server in list(SubprocessASGIServer._instances.values()):
            server.stop()


@pytest.fixture(scope="session")
def prefect_harness():
    """One temporary Prefect server for the whole session (cold start is 8-20 s here)."""
    from prefect.testing.utilities import prefect_test_harness

    with prefect_test_harness(server_startup_timeout=120):
        yield


def free_port() -> int:
    """A free TCP port on loopback."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def drain_prefect_workers() -> None:
    """Send what Prefect's event and log workers hold, and stop them. They are process-wide
    singletons bound to the first server they talk to: without this, task runs of the next
    server's flows (recorded from events) would go to the previous one."""
    from prefect.events.worker import EventsWorker
    from prefect.logging.handlers import APILogWorker

    with contextlib.suppress(RuntimeError):  # never started
        APILogWorker.instance().drain()
    EventsWorker.drain_all()


def server_artifacts(keys: list[str] | None = None, kind: str | None = None) -> list:
    """The current Prefect server's artifacts with these keys or of this type, newest first.

    Filtered on the server: the session's server holds every test's, past its 200-row page."""
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import (
        ArtifactFilter,
        ArtifactFilterKey,
        ArtifactFilterType,
    )
    from prefect.client.schemas.sorting import ArtifactSort

    only = ArtifactFilter(
        key=ArtifactFilterKey(any_=keys) if keys is not None else None,
        type=ArtifactFilterType(any_=[kind]) if kind is not None else None,
    )
    with get_client(sync_client=True) as client:
        return client.read_artifacts(artifact_filter=only, sort=ArtifactSort.CREATED_DESC)


@contextlib.contextmanager
def prefect_api(server: str):
    """This process's Prefect calls go to the real server at base URL `server` inside."""
    from prefect.settings import PREFECT_API_URL, temporary_settings

    drain_prefect_workers()
    try:
        with temporary_settings({PREFECT_API_URL: f"{server}/api"}):
            yield
    finally:
        drain_prefect_workers()


@pytest.fixture(scope="session")
def prefect_server(tmp_path_factory):
    """A real `prefect server start` on a free loopback port for the session, stopped at the end:
    its base URL (the API is URL/api). Healthy after ~25 s here."""
    home, port = tmp_path_factory.mktemp("prefect-server"), free_port()
    url = f"http://127.0.0.1:{port}"
    env = {**os.environ, "PREFECT_HOME": str(home), "PREFECT_UI_API_URL": f"{url}/api"}
    env.pop("PREFECT_API_URL", None)
    cmd = [sys.executable, "-m", "prefect", "server", "start", "--host", "127.0.0.1"]
    log = open(home / "server.log", "wb")  # noqa: SIM115  (closed below)
    proc = subprocess.Popen([*cmd, "--port", str(port)], env=env, stdout=log, stderr=log)
    try:
        for _ in range(180):
            if proc.poll() is not None:
                pytest.fail(f"prefect server exited: {(home / 'server.log').read_text()[-2000:]}")
            try:
                urllib.request.urlopen(f"{url}/api/health", timeout=2)
                break
            except OSError:
                time.sleep(1)
        else:
            pytest.fail("prefect server not healthy in 180 s")
        yield url
    finally:
        stop_process(proc)
        log.close()


@pytest.fixture(scope="session")
def _migrated_prefect_home(tmp_path_factory):
    """A PREFECT_HOME with its database migrated, once a session (about 10 s)."""
    home = tmp_path_factory.mktemp("prefect-home")
    env = {**os.environ, "PREFECT_HOME": str(home)}
    env.pop("PREFECT_API_URL", None)
    cmd = [sys.executable, "-m", "prefect", "server", "database", "upgrade", "-y"]
    ran = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert ran.returncode == 0, ran.stdout[-2000:] + ran.stderr[-2000:]
    return home


@pytest.fixture
def fresh_prefect_home(_migrated_prefect_home, tmp_path):
    """A PREFECT_HOME of the test's own, for a command's temporary server: a copy of a migrated
    one, so that server boots in 6-7 s instead of 12-13 s with the migrations."""
    import shutil

    return Path(shutil.copytree(_migrated_prefect_home, tmp_path / "prefect"))


def stop_process(proc: subprocess.Popen, timeout_s: float = 30) -> None:
    """SIGTERM a test's server or worker, SIGKILL it if it outlives timeout_s."""
    proc.terminate()
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()


@pytest.fixture(autouse=True)
def _one_thread():
    import torch

    torch.set_num_threads(1)
    yield


@pytest.fixture(scope="session")
def s3_server():
    """moto's S3 server on 127.0.0.1 (a real HTTP server, see tests/s3.py): its endpoint URL."""
    from s3 import make_bucket, moto_server

    with moto_server() as endpoint:
        make_bucket(endpoint)
        yield endpoint


@pytest.fixture
def s3_storage(s3_server, monkeypatch):
    """A fresh `s3://vlmvac-test/PREFIX` storage URL, with AWS_* set to the loopback server."""
    from s3 import BUCKET, environment, fresh_prefix

    monkeypatch.delenv("AWS_PROFILE", raising=False)
    for k, v in environment(s3_server).items():
        monkeypatch.setenv(k, v)
    return f"s3://{BUCKET}/{fresh_prefix()}"
