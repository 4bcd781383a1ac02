"""The progress of a backfill or a fleet: one object the CLI hands to the flow, down to each day.

It says whether each day draws its own bars (epochs, teacher queries) and the plots in its Prefect
artifact, and hands every finished day to its listeners: the terminal's bars (`flows.terminal`)
and the flow's Prefect progress artifact (`flows.artifacts.ProgressArtifact`).

Dask pickles a task's parameters even for worker threads in this process, so a Progress pickles
as a reference to itself: unpickled in the process that made it, it is that same object (a
run's `chain` task on a worker thread reports its days through it); in another process (a Dask
worker process, a remote cluster) it is a quiet one that draws no bars and tells no one, as the
flow reports the days those workers ran itself, from their results.
"""

from __future__ import annotations

import threading
import uuid
import weakref
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager

# Called with (run_id, day, the day's metrics row or None when it was already done).
DayListener = Callable[[str, int, "dict | None"], None]

# Every Progress alive in this process, by key: what a pickled one resolves to here.
_LIVE: weakref.WeakValueDictionary[str, Progress] = weakref.WeakValueDictionary()


class Progress:
    """Whether days draw their own bars and artifact plots, and who hears of each day as it ends
    (thread-safe)."""

    # slots: Prefect stores a flow's parameters as JSON where it can, and this object's repr
    # where it cannot; without a __dict__ it is always the repr
    __slots__ = ("__weakref__", "_key", "_listeners", "_lock", "bars", "plots")

    def __init__(
        self, bars: bool = False, listeners: Iterable[DayListener] = (), plots: bool = True
    ):
        self.bars = bars
        self.plots = plots  # off, a day's artifact skips its plots (about 1 s a day on 2 cores)
        self._listeners = list(listeners)
        self._lock = threading.Lock()
        self._key = uuid.uuid4().hex
        _LIVE[self._key] = self

    @contextmanager
    def listening(self, listener: DayListener) -> Iterator[DayListener]:
        """`listener` hears of every day that ends inside the block."""
        with self._lock:
            self._listeners.append(listener)
        try:
            yield listener
        finally:
            with self._lock:
                self._listeners.remove(listener)

    def day_done(self, run_id: str, day: int, row: dict | None) -> None:
        """One more day of a run ended (row None: it was already done); tell every listener."""
        with self._lock:  # one day at a time, from the flow or a worker thread
            for listen in self._listeners:
                listen(run_id, day, row)

    def __reduce__(self) -> tuple[Callable[[str, bool], Progress], tuple[str, bool]]:
        return _find, (self._key, self.plots)

    def __repr__(self) -> str:
        return f"Progress(bars={self.bars}, plots={self.plots}, listeners={len(self._listeners)})"


def _find(key: str, plots: bool = True) -> Progress:
    """The Progress `key` names when it lives in this process, else a quiet one (its plots
    setting kept: a day on another process draws what the command asked for)."""
    return _LIVE.get(key) or Progress(plots=plots)
