"""Torch's CPU threads for the runs that train in this process: the free cores, shared fairly.

Runs side by side in worker threads of one process (backfill, fleet, reproduce on Dask) count
themselves in `RUNNING`; a run whose threads are automatic (`--threads 0`) takes
`fair_share(RUNNING.count)` each time it sets them (at the start of each day and before each
fit), so a run whose neighbours have finished trains on their cores too. Torch keeps the intra-op
thread count per thread once a thread has used it (a new thread starts from the last value set
anywhere), so each run sets its own, in the thread that trains.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator
from contextlib import contextmanager

# Automatic threads stop here: the student's convolutions are small, and this cap is the most
# we have measured (bench/train_speed.py on 2 cores); --threads N goes past it.
AUTO_MAX = 2


def cpu_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS says, else all)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # macOS and Windows have no affinity call
        return os.cpu_count() or 1


def fair_share(running: int, cores: int | None = None, cap: int = AUTO_MAX) -> int:
    """Threads for one of `running` runs sharing `cores`: at least 1, at most `cap`."""
    cores = cpu_cores() if cores is None else cores
    return max(1, min(cap, cores // max(1, running)))


class Running:
    """How many runs train in this process now (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._count = 0

    @property
    def count(self) -> int:
        """Runs inside `claim` now."""
        with self._lock:
            return self._count

    @contextmanager
    def claim(self) -> Iterator[None]:
        """Count one run as running while inside."""
        with self._lock:
            self._count += 1
        try:
            yield
        finally:
            with self._lock:
                self._count -= 1


RUNNING = Running()


def auto_threads(n: int = 0) -> int:
    """`n` when set, else this process's fair share of its cores for the runs in it now."""
    return n if n > 0 else fair_share(RUNNING.count)


def set_threads(n: int) -> int:
    """Pin torch's CPU threads in this thread: n, or 0 for this process's fair share of its
    cores now (`student.cores`); oversubscribing a small CPU costs 5-10x."""
    import torch  # deferred: ~1 s to load, and only the nights that train need it

    n = auto_threads(n)
    torch.set_num_threads(n)
    return n
