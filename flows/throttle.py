"""The fleet-wide throttle on teacher requests: a Prefect global concurrency limit.

Every teacher request of a run with `teacher_fleet_limit > 0` holds one slot of the global
concurrency limit `vlmvac-teacher` while it is in flight, so all the runs of a fleet, on any
number of workers and machines, keep at most that many requests at the teacher's API together.
`prefect gcl inspect vlmvac-teacher` shows it, `prefect gcl update vlmvac-teacher --limit N`
changes it for the whole fleet. Runs without a fleet limit never talk to it.
"""

from __future__ import annotations

import functools
import threading

from prefect.client.orchestration import get_client
from prefect.client.schemas.actions import (
    GlobalConcurrencyLimitCreate,
    GlobalConcurrencyLimitUpdate,
)
from prefect.concurrency.sync import concurrency
from prefect.exceptions import ObjectAlreadyExists, ObjectNotFound

from vlmvac.config import RunConfig
from vlmvac.teacher import Throttle

TEACHER_LIMIT = "vlmvac-teacher"  # the global concurrency limit's name: keep it stable
_CREATING = threading.Lock()  # one creator per process: a fleet's worker threads start together


def ensure_teacher_limit(slots: int, update: bool = False) -> str:
    """Create the `vlmvac-teacher` limit with `slots` when missing (update: set it to `slots`
    when it exists); what was done, in words.

    The fleet's runs find it made by their flow before they fan out (`flows.fanout.run_chains`):
    two processes creating it at once make the server log a traceback (a UNIQUE constraint
    failed), though the one that lost finds the other's limit and goes on.
    """
    with _CREATING, get_client(sync_client=True) as client:
        try:
            found = client.read_global_concurrency_limit_by_name(TEACHER_LIMIT)
        except ObjectNotFound:
            try:
                client.create_global_concurrency_limit(
                    GlobalConcurrencyLimitCreate(name=TEACHER_LIMIT, limit=slots)
                )
                return f"created global concurrency limit {TEACHER_LIMIT} with {slots} slot(s)"
            except ObjectAlreadyExists:  # another run created it meanwhile
                found = client.read_global_concurrency_limit_by_name(TEACHER_LIMIT)
        if update and (found.limit != slots or not found.active):
            client.update_global_concurrency_limit(
                TEACHER_LIMIT, GlobalConcurrencyLimitUpdate(limit=slots, active=True)
            )
            return f"set global concurrency limit {TEACHER_LIMIT} to {slots} slot(s)"
        return f"global concurrency limit {TEACHER_LIMIT} has {found.limit} slot(s)"


def teacher_throttle(cfg: RunConfig) -> Throttle | None:
    """The run's teacher throttle: a slot of `vlmvac-teacher` per request (None: no fleet limit).

    The limit is created with `cfg.teacher_fleet_limit` slots when it does not exist yet; an
    existing one keeps its slots (set by `vlmvac deploy` or `prefect gcl`).
    """
    if not cfg.teacher_fleet_limit:
        return None
    ensure_teacher_limit(cfg.teacher_fleet_limit)
    # strict: a limit deleted while runs go on fails their requests instead of silently
    # letting the whole fleet through
    return functools.partial(concurrency, TEACHER_LIMIT, occupy=1, strict=True)
