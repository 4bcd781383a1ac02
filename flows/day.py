"""The operating day under Prefect, and the nightly run.

`vlmvac.pipeline.day.Day.run(cfg, day)` runs a day; here it runs under Prefect in two ways, with
the same backends (the API key from its Secret block, the fleet's teacher throttle), artifacts
and summary log line: `day_flow`, the `operating-day` flow with a task per step, and
`day_in_task`, the whole day inside the caller's task. The flow that fans days out chooses one of
them once, as a `DayRunner` (`AS_FLOW` or `IN_TASK`). `nightly` runs a run's next day.

python -m flows.day   # runs day 1 of the default replay run under ./storage
"""

# No `from __future__ import annotations`: Prefect builds each flow's parameter model from
# these annotations, and a served run (loaded from the file entrypoint) cannot resolve them as
# strings (`NightlyModel is not fully defined`).

from collections.abc import Callable
from dataclasses import dataclass

from prefect import flow, get_run_logger, task
from prefect.blocks.system import Secret
from prefect.cache_policies import NO_CACHE
from prefect.runtime import flow_run

from vlmvac.config import RunConfig
from vlmvac.pipeline.backends import Backends, build_backends
from vlmvac.pipeline.day import Day
from vlmvac.pipeline.runs import next_day
from vlmvac.teacher.base import TeacherUnavailable

from .artifacts import publish_day, publish_html
from .params import RunConfigModel, run_config
from .progress import Progress
from .throttle import TEACHER_LIMIT, teacher_throttle

# Coarse tasks, one per step of `vlmvac.pipeline.day.Day`: Prefect costs ~10 ms a task, so never one task
# per frame. Inputs are frames and arrays, so nothing is cached by input hash (NO_CACHE).
_opts = dict(cache_policy=NO_CACHE, persist_result=False)
ingest = task(Day.ingest, name="ingest", retries=2, retry_delay_seconds=5, **_opts)
gate = task(Day.gate, name="gate", **_opts)


def _transient(task, task_run, state) -> bool:
    """Retry query-teacher only after a failure that is not the teacher's (a crash, a disk hiccup).

    A day the breaker or the failure limit stopped raises a TeacherUnavailable that is not
    transient: its requests were already retried within their bounds, so the step again would
    only ask a dead endpoint the same again (a later run asks the day again).
    """
    try:
        state.result()
    except TeacherUnavailable as e:
        return e.transient
    except Exception:
        return True
    return False


# A real teacher is a remote API: per-frame failures are recorded inside the task (the client
# already retried each request within its bounds); the task retries only other failures.
# The `teacher` tag lets a Prefect concurrency limit cap the tasks that call it
# (`prefect concurrency-limit create teacher 2`); `teacher_fleet_limit` caps the requests
# themselves across the fleet (flows/throttle.py).
TEACHER_TAG = "teacher"
query_teacher = task(
    Day.query_teacher,
    name="query-teacher",
    retries=2,
    retry_delay_seconds=[10, 30],
    retry_condition_fn=_transient,
    tags=[TEACHER_TAG],
    **_opts,
)
append_to_pool = task(
    Day.append_to_pool, name="append-to-pool", retries=2, retry_delay_seconds=2, **_opts
)
evaluate = task(Day.evaluate, name="evaluate", **_opts)
build_buffer = task(Day.build_buffer, name="build-buffer", **_opts)
fine_tune = task(Day.fine_tune, name="fine-tune", **_opts)
evaluate_holdout = task(Day.evaluate_holdout, name="evaluate-holdout", **_opts)
record_metrics = task(
    Day.record_metrics, name="record-metrics", retries=2, retry_delay_seconds=2, **_opts
)


def _api_key(cfg: RunConfig) -> str | None:
    """The teacher's API key from a Prefect Secret block (never a flow parameter)."""
    if not cfg.endpoint.api_key_secret:
        return None
    return Secret.load(cfg.endpoint.api_key_secret).get()


def day_backends(cfg: RunConfig, day: int) -> Backends:
    """A day's backends under Prefect: the API key from its Secret block and, with a fleet
    limit, each teacher request inside a slot of `vlmvac-teacher`."""
    throttle = teacher_throttle(cfg)
    if throttle is not None:
        get_run_logger().info(
            "%s day %d: each teacher request holds a slot of the global concurrency limit %s",
            cfg.run_id,
            day,
            TEACHER_LIMIT,
        )
    return build_backends(cfg, api_key=_api_key(cfg), throttle=throttle)


def _day_name() -> str:
    """operating-day runs: RUN-day-N."""
    p = flow_run.parameters
    return f"{run_config(p['config']).run_id}-day-{p['day']}"


def _nightly_name() -> str:
    """nightly runs: nightly-RUN."""
    return f"nightly-{run_config(flow_run.parameters['config']).run_id}"


@flow(name="operating-day", flow_run_name=_day_name)
def day_flow(
    config: RunConfigModel, day: int, restart: bool = False, progress: Progress | None = None
) -> dict:
    """`Day.run` as a flow, a task per step: ingest -> gate -> query teacher -> append to pool ->
    evaluate -> buffer -> fine-tune -> evaluate holdout -> record metrics.

    restart: this is day 1 of redoing every day, so changed settings replace the stored ones.
    progress: whether the day draws its own bars (none when not given) and its artifact's plots
    (drawn when not given).
    """
    cfg = run_config(config)
    bars = progress is not None and progress.bars
    d = Day.start(cfg, day, day_backends(cfg, day), progress=bars, restart=restart)
    ing = ingest(d)
    gated = gate(d, ing)
    results = query_teacher.with_options(timeout_seconds=cfg.query_timeout_s)(d, ing, gated)
    counts = append_to_pool(d, ing, gated, results)
    scores = evaluate(d, ing, gated, results)
    buf = build_buffer(d, gated.student)
    trained = fine_tune.with_options(timeout_seconds=cfg.fine_tune_timeout_s)(d, buf, gated.student)
    evaluate_holdout(d, trained)
    row = record_metrics(d, ing, counts, scores, trained)
    _published(cfg, row, progress)
    return row


def day_in_task(
    config: RunConfigModel, day: int, restart: bool = False, progress: Progress | None = None
) -> dict:
    """`Day.run` inside the caller's task: the day flow's backends, artifacts and summary log
    line, without a flow and a task per step."""
    cfg = run_config(config)
    bars = progress is not None and progress.bars
    row = Day.run(cfg, day, day_backends(cfg, day), progress=bars, restart=restart)
    _published(cfg, row, progress)
    return row


def _day_as_flow(
    config: dict, day: int, restart: bool = False, progress: Progress | None = None
) -> dict:
    """`day_flow` as a plain module-level function: a flow object does not pickle by reference."""
    return day_flow(config, day, restart=restart, progress=progress)


@dataclass(frozen=True)
class DayRunner:
    """How a chain runs each of its days, chosen once by the flow that fans them out."""

    run: Callable[..., dict]
    # A dozen task runs a day, through the Prefect client of the process that runs it: in-process
    # worker threads suit it, worker processes cost the server more than the day's work.
    task_per_step: bool

    def __call__(
        self, config: dict, day: int, restart: bool = False, progress: Progress | None = None
    ) -> dict:
        """The day's metrics row."""
        return self.run(config, day, restart=restart, progress=progress)


AS_FLOW = DayRunner(_day_as_flow, task_per_step=True)
IN_TASK = DayRunner(day_in_task, task_per_step=False)


def _published(cfg: RunConfig, row: dict, progress: Progress | None) -> None:
    """The day's artifacts (with plots unless `progress` says none) and its summary log line."""
    publish_day(cfg, row, plots=progress is None or progress.plots)
    _log_day(cfg, row)


def _log_day(cfg: RunConfig, row: dict) -> None:
    get_run_logger().info(
        "%s day %d: F1 %.3f, %d/%d frames queried, %d trained, %.1f s training, %.0f J (%s)",
        cfg.run_id,
        row["day"],
        row["f1"] or 0.0,
        row["queries"],
        row["frames"],
        row["train_samples"],
        row["train_seconds"],
        row["energy_j"],
        row["energy_source"],
    )


@flow(name="nightly", flow_run_name=_nightly_name)
def nightly(config: RunConfigModel, html: bool = False, last_day: int | None = None) -> dict:
    """The next unfinished day of a run: what the nightly deployment executes.

    html: also write STORAGE/report/report.html and link it in a markdown artifact.
    last_day: once that day is done, a firing runs nothing and returns {run_id, finished} (None:
    the run goes on every night).
    """
    cfg = run_config(config)
    day = next_day(cfg)
    if last_day is not None and day > last_day:
        get_run_logger().info(
            "run %s finished its last day (%d); nothing to do tonight", cfg.run_id, last_day
        )
        return {"run_id": cfg.run_id, "finished": last_day}
    row = day_flow(cfg.to_dict(), day)
    if html:
        get_run_logger().info("HTML report: %s", publish_html(cfg))
    return row


if __name__ == "__main__":
    day_flow(RunConfig().to_dict(), 1)
