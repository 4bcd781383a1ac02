"""Free cores: a run whose threads are automatic trains on its share of the cores, counted by
thread count (never by wall time)."""

import threading

import pytest
from tiny import tiny_config

from vlmvac.student import cores


@pytest.fixture
def two_cores(monkeypatch: pytest.MonkeyPatch) -> None:
    """A 2-core machine, whatever this one has."""
    monkeypatch.setattr(cores, "cpu_cores", lambda: 2)


@pytest.mark.parametrize(
    ("running", "n_cores", "cap", "want"),
    [(0, 2, 2, 2), (1, 2, 2, 2), (2, 2, 2, 1), (3, 2, 2, 1), (1, 1, 2, 1), (1, 16, 2, 2)]
    + [(2, 16, 8, 8), (3, 16, 8, 5), (20, 16, 8, 1)],
)
def test_the_fair_share_divides_the_cores_among_the_runs(running, n_cores, cap, want) -> None:
    assert cores.fair_share(running, n_cores, cap) == want


def test_threads_given_are_kept_and_automatic_ones_follow_the_running_runs(two_cores) -> None:
    assert cores.auto_threads(3) == 3  # --threads N is the user's
    assert cores.auto_threads(0) == 2  # alone: both cores
    held, release = threading.Event(), threading.Event()

    def neighbour() -> None:
        with cores.RUNNING.claim():
            held.set()
            release.wait(10)

    t = threading.Thread(target=neighbour)
    with cores.RUNNING.claim():
        assert cores.RUNNING.count == 1 and cores.auto_threads(0) == 2
        t.start()
        assert held.wait(10)
        assert cores.RUNNING.count == 2 and cores.auto_threads(0) == 1
        release.set()
        t.join(10)
        assert cores.RUNNING.count == 1 and cores.auto_threads(0) == 2  # the neighbour finished
    assert cores.RUNNING.count == 0


def test_a_day_trains_on_the_cores_its_neighbours_leave_free(two_cores, tmp_path) -> None:
    from vlmvac.pipeline.day import Day

    cfg = tiny_config(tmp_path, threads=0, base="scratch", holdout_frames=0)
    alone = Day.run(cfg, 1)
    assert alone["train_threads"] == 2
    with cores.RUNNING.claim(), cores.RUNNING.claim():  # this run and one beside it
        beside = Day.run(cfg, 2)
    assert beside["train_threads"] == 1
    fixed = Day.run(tiny_config(tmp_path, threads=1, base="scratch", holdout_frames=0), 3)
    assert fixed["train_threads"] == 1


def test_worker_processes_get_the_share_of_the_chains_running_when_submitted(two_cores) -> None:
    from flows.fanout import day_config
    from vlmvac.config import RunConfig

    auto, fixed = RunConfig(threads=0), RunConfig(threads=3)
    assert day_config(auto, 2, None, in_process=False)["threads"] == 1
    assert day_config(auto, 1, None, in_process=False)["threads"] == 2  # the last chain left
    assert day_config(auto, 1, "tcp://h:1", in_process=False)["threads"] == 1  # cores unknown
    assert day_config(auto, 2, None, in_process=True)["threads"] == 0  # decided by each day
    assert day_config(fixed, 2, None, in_process=False)["threads"] == 3


@pytest.mark.slow
@pytest.mark.usefixtures("prefect_harness")
def test_one_run_on_two_workers_trains_on_both_cores(two_cores, tmp_path) -> None:
    from flows.backfill import backfill
    from flows.progress import Progress

    cfg = tiny_config(tmp_path, threads=0).to_dict()
    rows = backfill(cfg, days=2, methods=["replay"], seeds=[0], workers=2, progress=Progress())
    assert [(r["day"], r["train_threads"]) for r in rows] == [(1, 2), (2, 2)]
