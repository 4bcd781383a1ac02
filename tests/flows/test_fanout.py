"""The fan-out's resume: a run's chain starts at its first day not done."""

import logging

from flows import fanout
from flows.progress import Progress
from vlmvac.config import RunConfig


def test_each_unfinished_run_starts_at_its_first_day_not_done(monkeypatch, tmp_path):
    runs = [RunConfig(storage=str(tmp_path), run_id=r) for r in ("all", "half", "none")]
    done = {("all", d) for d in range(1, 5)} | {("half", 1), ("half", 2), ("half", 4)}
    asked = []

    def day_done(cfg, day):
        asked.append((cfg.run_id, day))
        return (cfg.run_id, day) in done

    monkeypatch.setattr(fanout, "day_done", day_done)
    monkeypatch.setattr(fanout, "get_run_logger", lambda: logging.getLogger("test"))
    told = []
    progress = Progress(listeners=[lambda run, day, row: told.append((run, day, row))])
    left, firsts = fanout._unfinished(runs, 4, progress)
    assert [c.run_id for c in left] == ["half", "none"] and firsts == [3, 1]
    # the done days before each first day are told as skipped, and nothing past it is asked
    skipped = [("all", 1), ("all", 2), ("all", 3), ("all", 4), ("half", 1), ("half", 2)]
    assert told == [(run, day, None) for run, day in skipped]
    assert ("half", 4) not in asked and ("none", 2) not in asked
