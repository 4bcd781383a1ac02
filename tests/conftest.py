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
