"""Chains of days side by side: each chain (one run) runs its days once, in day order, on Dask.

`run_chains` is what `backfill --workers K` and `fleet` share, and `run_chain` is the one loop
over a run's days. With one worker and no Dask address each run's `run_chain` runs in this
process, one run after another, and no cluster is started. Otherwise the chains
are submitted through prefect-dask's `DaskTaskRunner`: to a `distributed.LocalCluster` of K
workers (one thread each) or to an existing scheduler at `dask_address`. Torch's threads, when
automatic (`--threads 0`), are the fair share of the cores among the chains running at the time
(`day_config`), so a chain whose neighbours have finished trains on their cores too.
A chain holds one worker thread from its first day to its last, as in a thread pool, and a chain
not started yet waits for a free thread, the longest (cumulative) first.

- Days in a task (fleet): worker processes, and each day of a chain is one `chain-day` task
  (`RUN-day-N`) running `flows.day.IN_TASK` (`Day.run` with the day's artifacts and log
  line). Day d+1 is submitted when day d is done, never after a day that failed or was not
  done. On 2 cores the dozen task runs of a day flow cost the temporary server more than the
  day's own work at small sizes (bench/fleet.py: 2 workers over 1, 1.1x with day flows, 1.6x
  without).
- Day flows (backfill, `fleet --day-flows`): worker threads in this process, as their many task
  runs go through its one Prefect client, and a run's days are one `chain` task (`RUN`,
  `run_chain`) whose days are `operating-day` flows (`flows.day.AS_FLOW`, a task per step),
  each reported to the progress as it ends. On `--dask-address` they are `chain-day` tasks, as
  days in a task are.

How the workers reach Prefect. With no PREFECT_API_URL the flow talks to the temporary server
Prefect started in this process, and its settings say `api.url = None`. prefect-dask ships the
flow's settings to each task, so a worker would start a temporary server of its own (its own
SQLite under PREFECT_HOME, not the flow's UI). `worker_settings` therefore submits the tasks
under the API URL this flow's client really uses (the temporary server's loopback address, or
the configured one): each day's `operating-day` flow, its tasks, artifacts and logs land on the
same server as the parent flow, from whichever worker ran it. A remote cluster (`--dask-address`)
must reach that URL too: run the flow against a real `prefect server start` and set
PREFECT_API_URL to an address the workers can reach.

Resume. A day is skipped when `vlmvac.pipeline.runs.day_done` says it finished (its metrics row and a
whole checkpoint); every write of a (run, day) partition replaces the previous one, so a day
killed half-way (the CLI, or a worker: Dask reruns its task elsewhere) is simply run again and
no row is duplicated or lost.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from prefect import get_run_logger, task
from prefect.cache_policies import NO_CACHE
from prefect.client.orchestration import get_client
from prefect.events.worker import EventsWorker
from prefect.logging.handlers import APILogWorker
from prefect.settings import PREFECT_API_URL, temporary_settings

from vlmvac.config import RunConfig
from vlmvac.pipeline.backends import STRATEGIES
from vlmvac.pipeline.runs import day_done
from vlmvac.student.cores import RUNNING, fair_share

from .day import AS_FLOW, DayRunner
from .progress import Progress

# What a worker process needs before torch or sklearn load: one thread each, the CLI's marker (so
# a killed command's reaper stops its workers too) and Prefect's offline settings are inherited.
WORKER_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def chain_day(
    config: dict,
    run_id: str,
    day: int,
    force: bool,
    previous: dict | None,
    run_day: DayRunner = AS_FLOW,
    progress: Progress | None = None,
) -> dict:
    """Day `day` of one run's chain: skipped when done, blocked after a day that is not, else
    `run_day`. progress: whether the day draws its own bars. Returns
    {run_id, day, status: ran|failed|skipped|blocked, row (the metrics row, when run)}.
    """
    cfg = RunConfig.from_dict(config)
    logger = get_run_logger()
    out = {"run_id": run_id, "day": day, "row": None}
    if previous is not None and previous["status"] in ("failed", "blocked"):
        return {**out, "status": "blocked"}
    if not force and day_done(cfg, day):
        logger.info("%s day %d already done, skipped (--force redoes it)", run_id, day)
        return {**out, "status": "skipped"}
    row = run_day(cfg.to_dict(), day, restart=force and day == 1, progress=progress)
    if row.get("failed"):
        logger.warning(
            "%s day %d: %d teacher request(s) failed, so the day is not done; the run stops "
            "here and a re-run asks them again",
            run_id,
            day,
            row["failed"],
        )
        return {**out, "status": "failed", "row": row}
    return {**out, "status": "ran", "row": row}


chain_day_task = task(
    chain_day,
    name="chain-day",
    task_run_name="{run_id}-day-{day}",
    cache_policy=NO_CACHE,
    persist_result=False,
)


# Dask's own monitoring, off on the clusters we start: nothing reads it (no dashboard), and its
# worker profiler samples every thread's stack each 10 ms and its memory monitor polls psutil
# each 100 ms, under the GIL the training threads need between torch ops. bench/fanout.py
# measures two trainings side by side with and without it: within this machine's +-10% noise
# on 2 cores. Work stealing has nothing to do here: each worker thread holds one chain.
QUIET_DASK = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.gil.enabled": False,
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.admin.tick.interval": "500ms",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.scheduler.work-stealing": False,
}


def run_chain(
    config: dict,
    run_id: str,
    days: int,
    force: bool,
    progress: Progress,
    run_day: DayRunner = AS_FLOW,
    first: int = 1,
) -> list[dict]:
    """Days first..days of one run in order, each told to `progress` as it ends; stops after a
    day not done. Runs in the flow's own process (`progress` is the flow's), in the flow's
    thread or a Dask worker thread, counted among the process's running runs, so automatic
    threads share its cores."""
    outs, prev = [], None
    with RUNNING.claim():
        for day in range(first, days + 1):
            prev = chain_day(config, run_id, day, force, prev, run_day, progress)
            progress.day_done(run_id, day, prev["row"])
            outs.append(prev)
            if prev["status"] == "failed":
                break
    return outs


chain_task = task(
    run_chain, name="chain", task_run_name="{run_id}", cache_policy=NO_CACHE, persist_result=False
)


def dask_runner(workers: int, address: str | None = None, processes: bool = True):
    """prefect-dask's DaskTaskRunner: a LocalCluster of `workers` processes (or, processes=False,
    worker threads in this process), or the cluster at `address`."""
    from prefect_dask import DaskTaskRunner  # deferred: Dask loads in ~1 s; one worker needs none

    if address:
        return DaskTaskRunner(address=address)
    cluster = dict(
        n_workers=workers,
        threads_per_worker=1,
        processes=processes,
        dashboard_address=None,
        silence_logs=logging.ERROR,  # the cluster's own chatter; the progress display says enough
    )
    if processes:  # threads share this process's environment
        cluster["env"] = {**WORKER_ENV}
    return DaskTaskRunner(cluster_kwargs=cluster)


@contextmanager
def worker_settings() -> Iterator[None]:
    """Tasks submitted inside report to the API this flow uses, even Prefect's temporary one."""
    with get_client(sync_client=True) as client:
        url = str(client.api_url)
    with temporary_settings(updates={PREFECT_API_URL: url}):
        yield


def parallel(workers: int, address: str | None) -> bool:
    """Whether the days fan out over Dask (more than one worker, or a cluster named)."""
    return bool(address) or workers > 1


def run_chains(
    runs: list[RunConfig],
    days: int,
    force: bool,
    progress: Progress,
    workers: int = 1,
    address: str | None = None,
    run_day: DayRunner = AS_FLOW,
) -> list[dict]:
    """Days 1..days of every run, each run's days in order, each told to `progress` as it ends;
    the metrics rows of the days run.

    A day whose teacher requests partly failed is not done, and its run stops there. A day that
    raised stops its run too; the first such error is raised once every other run has finished.
    """
    firsts = [1] * len(runs)
    if not force:
        runs, firsts = _unfinished(runs, days, progress)
        if not runs:  # all done: no cluster to start
            return []
    limit = max((cfg.teacher_fleet_limit for cfg in runs), default=0)
    if limit:  # once, here: runs creating it at once race on the server (a traceback in its log)
        from .throttle import ensure_teacher_limit

        get_run_logger().info(ensure_teacher_limit(limit))
    if not parallel(workers, address):
        outs = []
        for cfg, first in zip(runs, firsts):
            outs += run_chain(cfg.to_dict(), cfg.run_id, days, force, progress, run_day, first)
        return [o["row"] for o in outs if o["row"] is not None]
    return _run_on_dask(runs, firsts, days, force, progress, workers, address, run_day)


def _unfinished(
    runs: list[RunConfig], days: int, progress: Progress
) -> tuple[list[RunConfig], list[int]]:
    """The runs with a day of 1..days not done, and each one's first such day; the done days
    before it are told as skipped, so a chain starts where its run stopped."""
    left, firsts = [], []
    for cfg in runs:
        first = next((d for d in range(1, days + 1) if not day_done(cfg, d)), None)
        done = days if first is None else first - 1
        if done:
            get_run_logger().info(
                "%s days 1-%d already done, skipped (--force redoes them)", cfg.run_id, done
            )
        for day in range(1, done + 1):
            progress.day_done(cfg.run_id, day, None)
        if first is not None:
            left.append(cfg)
            firsts.append(first)
    return left, firsts


def _run_on_dask(
    runs: list[RunConfig],
    firsts: list[int],
    days: int,
    force: bool,
    progress: Progress,
    workers: int,
    address: str | None,
    run_day: DayRunner,
) -> list[dict]:
    import dask  # deferred: Dask loads in ~1 s, and one worker runs without it
    from distributed import as_completed

    logger = get_run_logger()
    # A method that retrains from the base on everything each night (cumulative) has the longest
    # runs: start them first.
    waiting = sorted(range(len(runs)), key=lambda i: STRATEGIES[runs[i].method](runs[i]).warm_start)
    index = {cfg.run_id: i for i, cfg in enumerate(runs)}
    outcomes, errors, where = {}, [], {}
    lock = threading.Lock()

    def record(out: dict, told: bool = False) -> None:  # told: `run_chain` told the progress
        with lock:
            outcomes[index[out["run_id"]], out["day"]] = out
        if not told:
            progress.day_done(out["run_id"], out["day"], out["row"])

    # Day flows (a dozen task runs a day) go through this process's own Prefect client from
    # in-process worker threads: from worker processes they cost the server more than the
    # day's work on 2 cores (bench/fleet.py). There a run's days are one `chain` task, as in a
    # thread pool: a `chain-day` task wrapping each `operating-day` flow costs the server a few
    # more writes a day (bench/demo_wall.py). Days in a task need no such care and keep a task
    # a day, so a killed worker process costs only its day.
    threads = run_day.task_per_step
    whole_runs = threads and not address
    quiet = dask.config.set(QUIET_DASK) if not address else contextlib.nullcontext()
    with quiet, dask_runner(workers, address, processes=not threads) as runner, worker_settings():
        pending = as_completed(loop=runner.client.loop)

        def submit(i: int, day: int, previous: dict | None) -> None:
            cfg = runs[i]
            # the chains running once this one is: the ones in flight, and while some wait, all
            running = min(_threads(runner.client, workers, address), len(where) + 1 + len(waiting))
            config = day_config(cfg, running, address, whole_runs)
            params = dict(config=config, run_id=cfg.run_id, force=force, run_day=run_day)
            params.update(progress=progress)  # pickled as a reference (flows/progress.py)
            if whole_runs:
                params.update(days=days, first=day)
                fut = runner.submit(chain_task, parameters=params)
            else:
                params.update(day=day, previous=previous)
                fut = runner.submit(chain_day_task, parameters=params)
            where[fut.wrapped_future] = (fut, i, day)
            pending.add(fut.wrapped_future)

        def start_chains() -> None:
            # A chain holds one worker thread until its last day, as a thread pool would: were
            # every chain's next day queued at once, Dask would hand a worker the next chain's
            # day 1 before the running chain's day 2 was ready, and the longest chain would
            # finish last, alone.
            free = _threads(runner.client, workers, address) - len(where)
            while waiting and free > 0:
                i = waiting.pop(0)
                submit(i, firsts[i], None)
                free -= 1

        start_chains()
        for done in pending:
            fut, i, day = where.pop(done)
            try:
                out = fut.result()
            except Exception as e:  # kept, raised once the other runs are done
                name = runs[i].run_id if whole_runs else f"{runs[i].run_id} day {day}"
                logger.error("%s: %s: %s", name, type(e).__name__, e)
                errors.append(e)
                out = None
            if out is not None and whole_runs:
                for o in out:
                    record(o, told=True)
            elif out is not None:
                record(out)
                if out["status"] in ("ran", "skipped") and day < days:
                    submit(i, day + 1, out)  # the chain keeps its thread
            start_chains()
        if not address and not threads:  # our worker processes exit next: flush them first
            try:
                runner.client.run(_flush_prefect)
            except Exception as e:  # a worker lost now loses only its last log lines
                logger.warning("Dask workers not flushed (%s: %s)", type(e).__name__, e)
    if errors:
        raise errors[0]
    return [outcomes[k]["row"] for k in sorted(outcomes) if outcomes[k]["row"] is not None]


def _threads(client, workers: int, address: str | None) -> int:
    """How many days can run at once: our cluster's workers, or the threads of the cluster at
    `address` now (it may grow; at least one)."""
    if not address:
        return workers
    return max(1, sum(client.nthreads().values()))


async def _flush_prefect() -> None:
    """On a worker: send its buffered Prefect logs and events (a closing worker would drop them)."""
    for service in (APILogWorker, EventsWorker):
        await service.drain_all(timeout=10, at_exit=False)


def day_config(cfg: RunConfig, running: int, address: str | None, in_process: bool) -> dict:
    """A run's config as submitted beside `running` chains (itself included): automatic threads
    (`--threads 0`) stay automatic in this process's worker threads (each day takes the fair
    share of the chains running then, `vlmvac.student.cores`), are the fair share of this
    machine's cores in worker processes, and one thread on a cluster whose cores we do not know."""
    config = cfg.to_dict()
    if cfg.threads or in_process:
        return config
    return {**config, "threads": 1 if address else fair_share(running)}
