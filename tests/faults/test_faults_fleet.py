"""A fleet's shared state under races (issue 32): the teacher's global concurrency limit is made
once, by the flow, before its runs fan out."""

from __future__ import annotations

import contextlib
import contextvars
import threading
from pathlib import Path

import pytest
from conftest import prefect_api


def _no_limit(client) -> None:
    from prefect.exceptions import ObjectNotFound

    from flows.throttle import TEACHER_LIMIT

    with contextlib.suppress(ObjectNotFound):
        client.delete_global_concurrency_limit_by_name(TEACHER_LIMIT)


@pytest.fixture
def no_teacher_limit(prefect_server: str):
    """No `vlmvac-teacher` limit on the session's server before the test nor after it: one left
    behind keeps its slots, and would hold a later test's fleet to them."""
    from prefect.client.orchestration import get_client

    def clear() -> None:
        with prefect_api(prefect_server), get_client(sync_client=True) as client:
            _no_limit(client)

    clear()
    yield
    clear()


def _at_once(target, args: list) -> None:
    """`target(a)` for each of `args`, each in a thread, all let go together (under this
    thread's Prefect settings, which live in a context variable)."""
    start = threading.Barrier(len(args))

    def run(a) -> None:
        start.wait()
        target(a)

    threads = [threading.Thread(target=contextvars.copy_context().run, args=(run, a)) for a in args]
    for t in threads:
        t.start()
    for t in threads:
        t.join()


def _counted_creates(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    from prefect.client.orchestration import SyncPrefectClient

    made: list[str] = []
    create = SyncPrefectClient.create_global_concurrency_limit

    def counted(self, limit):
        made.append(limit.name)
        return create(self, limit)

    monkeypatch.setattr(SyncPrefectClient, "create_global_concurrency_limit", counted)
    return made


@pytest.mark.slow
def test_the_fleet_limit_is_made_once_before_the_runs_fan_out(
    prefect_server: str, no_teacher_limit, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from prefect import flow
    from prefect.client.orchestration import get_client
    from tiny import tiny_config

    import flows.fanout as fanout
    from flows.progress import Progress
    from flows.throttle import TEACHER_LIMIT, teacher_throttle

    runs = [tiny_config(tmp_path / str(s), seed=s, teacher_fleet_limit=3) for s in range(4)]
    seen: dict[str, object] = {}

    def workers(runs, *a, **k) -> list:
        """The runs' first days starting at once, as a fleet's workers do."""
        with get_client(sync_client=True) as client:
            seen["limit"] = client.read_global_concurrency_limit_by_name(TEACHER_LIMIT).limit
        _at_once(teacher_throttle, runs)
        return []

    monkeypatch.setattr(fanout, "_run_on_dask", workers)

    @flow
    def fleet_like() -> list:
        return fanout.run_chains(runs, 1, True, Progress(), workers=2)

    with prefect_api(prefect_server):
        with get_client(sync_client=True) as client:
            _no_limit(client)
        made = _counted_creates(monkeypatch)
        assert fleet_like() == []
    assert seen["limit"] == 3  # there before any run's day began
    assert made == [TEACHER_LIMIT]  # and by the flow alone


@pytest.mark.slow
def test_threads_of_one_process_make_the_limit_once(
    prefect_server: str, no_teacher_limit, monkeypatch: pytest.MonkeyPatch
) -> None:
    from prefect.client.orchestration import get_client

    from flows.throttle import TEACHER_LIMIT, ensure_teacher_limit

    with prefect_api(prefect_server):
        with get_client(sync_client=True) as client:
            _no_limit(client)
        made = _counted_creates(monkeypatch)
        said: list[str] = []
        _at_once(lambda slots: said.append(ensure_teacher_limit(slots)), [2] * 6)
    assert made == [TEACHER_LIMIT] and len(said) == 6
    assert sum("created" in s for s in said) == 1
