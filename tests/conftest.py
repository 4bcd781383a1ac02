"""Shared test setup: offline, quiet, thread-limited, Prefect state in a temp dir."""

import os
import tempfile

# Before anything imports prefect or torch; `flows` sets the rest of the offline environment.
os.environ["PREFECT_HOME"] = tempfile.mkdtemp(prefix="vlmvac-prefect-")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest  # noqa: E402

import flows  # noqa: E402, F401


@pytest.fixture(scope="session")
def prefect_harness():
    """One temporary Prefect server for the whole session (cold start is 8-20 s here)."""
    from prefect.testing.utilities import prefect_test_harness

    with prefect_test_harness(server_startup_timeout=120):
        yield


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
