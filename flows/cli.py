"""The `vlmvac` command line: demo, backfill, day, report, sql, serve, deploy.

vlmvac demo                                   # the paper's 9-day protocol, offline, then the table
vlmvac backfill --days 9 --methods replay,naive,cumulative --seeds 0
vlmvac fleet --robots 8 --days 3 --workers 2    # 8 robots, each in its own home, on Dask
vlmvac report
vlmvac sql "SELECT day, method, f1, queries, energy_j FROM daily_metrics ORDER BY 1, 2"
vlmvac serve --cron "0 2 * * *"
vlmvac deploy --pool vlmvac --robots 3      # then: prefect worker start --pool vlmvac
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from pathlib import Path

from vlmvac.config import PAPER_METHODS
from vlmvac.errors import ClearError, UsageError
from vlmvac.pool.layout import StorageError
from vlmvac.printable import escape_controls
from vlmvac.storage import no_space

from .argtypes import (
    DAY,
    PORT,
    ROBOTS,
    SEED,
    SHARE,
    WORKERS,
    Number,
    Numbers,
    Parser,
    document_bounds,
    feature_list,
    memory_size,
    not_a_file,
    pool_url,
    prefect_name,
    weights_file,
)

# `from .` runs flows/__init__.py first: it sets Prefect's offline environment before prefect loads.
from .commands import (
    cmd_backfill,
    cmd_cluster_eval,
    cmd_day,
    cmd_demo,
    cmd_deploy,
    cmd_export,
    cmd_fleet,
    cmd_predict,
    cmd_pretrain,
    cmd_reproduce,
    cmd_serve,
)
from .commands_pool import cmd_migrate, cmd_report, cmd_sql
from .errors import late_server, no_traceback
from .options import (
    PER_RUN,
    add_force,
    add_format,
    add_methods,
    add_nightly,
    add_no_plots,
    add_run_options,
    add_runs,
    add_storage,
    add_teacher_profile,
    add_workers,
    checked_config,
)
from .terminal import add_verbosity, configure

Sub = argparse._SubParsersAction  # what each command builder adds its parser to

DEMO_EPOCHS = 6  # the demo's equal budget per night: the paper's protocol, fit for ~10 min


def _demo(sub: Sub) -> None:
    d = sub.add_parser(
        "demo", help="run the paper's 9-day protocol on the embedded defaults and print the table"
    )
    add_force(d)
    add_workers(d)
    add_no_plots(d)
    add_run_options(d, skip=(*PER_RUN, "days"), epochs=DEMO_EPOCHS)
    d.set_defaults(func=cmd_demo, protocol="demo")


def _reproduce(sub: Sub) -> None:
    rp = sub.add_parser(
        "reproduce",
        help="the paper's experiment: replay, naive, cumulative x seeds, equal epochs, Table I "
        "beside the paper's numbers",
    )
    add_runs(rp, "0,1,2", PAPER_METHODS)
    rp.add_argument(
        "--buffer-sizes",
        type=Numbers(Number.of_field("buffer_size")),
        default=None,
        help="comma-separated buffer sizes, a sweep: the buffered methods run at each (runs "
        "named ...-bSIZE past --buffer-size); Table I is --buffer-size's (default: it alone)",
    )
    add_format(rp, ("table", "json"), "table, or json: the last line is one JSON object")
    add_run_options(rp, skip=PER_RUN)
    rp.set_defaults(func=cmd_reproduce, protocol="reproduce")


def _pretrain(sub: Sub) -> None:
    pt = sub.add_parser(
        "pretrain",
        help="build (or show) the student's pretrained base (built-in or yolov8n): other floors "
        "and objects",
    )
    add_run_options(pt, skip=(*PER_RUN, "days"))
    pt.set_defaults(func=cmd_pretrain)


def _backfill(sub: Sub) -> None:
    b = sub.add_parser("backfill", help="run virtual days 1..N in order for each method and seed")
    add_runs(b, "0", PAPER_METHODS)
    add_run_options(b, skip=PER_RUN)
    b.set_defaults(func=cmd_backfill)


def _fleet(sub: Sub) -> None:
    f = sub.add_parser(
        "fleet",
        help="N robots, each in its own home, running days 1..D per method, fanned out on Dask",
    )
    f.add_argument("--robots", type=ROBOTS, required=True, help="robots robot-0..robot-{N-1}")
    add_methods(f, ("replay",))
    where = f.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=WORKERS,
        default=2,
        help="worker processes of a local Dask cluster, one thread each (default: 2)",
    )
    where.add_argument(
        "--dask-address",
        default=None,
        help="an existing Dask scheduler, e.g. tcp://10.0.0.5:8786, instead of a local cluster "
        "(its workers must reach PREFECT_API_URL and the storage)",
    )
    add_force(f)
    f.add_argument(
        "--day-flows",
        action="store_true",
        help="run each day as an operating-day flow with a task per step, as backfill does "
        "(default: one task a day through the library, with the same artifacts and logs)",
    )
    add_no_plots(f)
    add_run_options(f, skip=(*PER_RUN, "robot_id"))
    f.set_defaults(func=cmd_fleet)


def _day(sub: Sub) -> None:
    o = sub.add_parser("day", help="run one operating day of one run as a Prefect flow")
    o.add_argument(
        "--day", type=DAY, required=True, help="the virtual day (the previous day must be done)"
    )
    add_run_options(o, skip=("days",))
    o.set_defaults(func=cmd_day)


def _cluster_eval(sub: Sub) -> None:
    c = sub.add_parser(
        "cluster-eval",
        help="the paper's clustering study: do answer embeddings cluster experiences better "
        "than image features?",
    )
    c.add_argument(
        "--frames",
        type=Number.of_field("frames_per_day"),
        default=700,
        help="world frames across the 3 rooms (default: 700)",
    )
    c.add_argument(
        "--clusters",
        type=Number.of_field("n_clusters"),
        default=20,
        help="k-means clusters (default: 20)",
    )
    c.add_argument("--seed", type=SEED, default=0, help="seed (default: 0)")
    c.add_argument(
        "--features",
        type=feature_list,
        default=["language", "student", "colour"],
        help="comma-separated: language (MiniLM over the teacher's answers), student (the "
        "student's backbone), colour (OpenCV colour/texture), resnet50 (needs --resnet50-weights) "
        "(default: language,student,colour)",
    )
    c.add_argument(
        "--resnet50-weights",
        type=weights_file,
        default=None,
        help="a torchvision ResNet50 weights file (needs torchvision)",
    )
    add_format(c, ("table", "json"))
    add_storage(c)
    add_teacher_profile(c)
    c.set_defaults(func=cmd_cluster_eval, parser=c)


def _predict(sub: Sub) -> None:
    pr = sub.add_parser(
        "predict", help="run a day's student on an image or a folder; print boxes, draw PNGs"
    )
    pr.add_argument("path", type=Path, help="an image file or a folder of images")
    pr.add_argument(
        "--run", required=True, help="run id, e.g. replay-s0 (see: vlmvac sql 'SELECT * FROM runs')"
    )
    pr.add_argument("--day", type=DAY, required=True, help="use the student trained after this day")
    pr.add_argument(
        "--threshold",
        type=SHARE,
        default=0.5,
        help="draw and print boxes at or above this confidence (default: 0.5)",
    )
    pr.add_argument(
        "--out",
        type=not_a_file,
        default=None,
        help="folder for the drawn PNGs (default: STORAGE/predictions/RUN-day-N)",
    )
    add_storage(pr)
    pr.set_defaults(func=cmd_predict)


def _export(sub: Sub) -> None:
    ex = sub.add_parser("export", help="write a day's replay buffer as a dataset (YOLO format)")
    ex.add_argument("out", type=not_a_file, help="output folder")
    add_format(ex, ("yolo",), "dataset format")
    ex.add_argument("--run", required=True, help="run id, e.g. replay-s0")
    ex.add_argument("--day", type=DAY, required=True, help="the day whose buffer to export")
    add_storage(ex)
    ex.set_defaults(func=cmd_export)


def _report(sub: Sub) -> None:
    r = sub.add_parser("report", help="Table I, the per-day table and PNG plots from daily_metrics")
    add_storage(r)
    add_no_plots(r, help="do not write PNG plots")
    r.add_argument(
        "--html",
        type=Path,
        metavar="FILE",
        help="also write one self-contained HTML page (tables, plots, forgetting, buffers)",
    )
    r.set_defaults(func=cmd_report)


def _migrate(sub: Sub) -> None:
    m = sub.add_parser(
        "migrate", help="convert a storage of an older layout to the current one (once)"
    )
    add_storage(m)
    m.set_defaults(func=cmd_migrate)


def _sql(sub: Sub) -> None:
    q = sub.add_parser(
        "sql", help="read-only SQL over the pool: frames, experiences, buffer, daily_metrics, runs"
    )
    q.add_argument(
        "query", help="one SELECT/WITH/DESCRIBE statement; anything that writes is refused"
    )
    add_storage(q, check=pool_url)
    add_format(q, ("table", "csv", "json"))
    q.add_argument(
        "--limit",
        type=Number(int, 0, 1_000_000_000),
        default=10_000,
        help="row cap, said when it cuts (default: 10000; 0: none)",
    )
    q.add_argument(
        "--timeout",
        type=Number(float, 0.0, 86_400.0),
        default=300.0,
        help="seconds before the query stops (default: 300; 0: none)",
    )
    q.add_argument(
        "--memory-limit",
        type=memory_size,
        default="2GB",
        help="DuckDB memory limit for the query (default: 2GB)",
    )
    q.set_defaults(func=cmd_sql)


def _serve(sub: Sub) -> None:
    s = sub.add_parser(
        "serve", help="serve the nightly deployment: each cron firing runs the next day of a run"
    )
    s.add_argument(
        "--name",
        type=prefect_name,
        default="vlmvac-nightly",
        help="deployment name (default: vlmvac-nightly)",
    )
    s.add_argument(
        "--port",
        type=PORT,
        default=4200,
        help="port of the Prefect server started when PREFECT_API_URL is unset",
    )
    s.add_argument(
        "--no-server",
        action="store_true",
        help="do not start a Prefect server when PREFECT_API_URL is unset",
    )
    s.add_argument(
        "--html",
        action="store_true",
        help="after each night write STORAGE/report/report.html and link it in a markdown "
        "artifact (RUN-html-report)",
    )
    add_nightly(s)
    s.set_defaults(func=cmd_serve)


def _deploy(sub: Sub) -> None:
    from .deploy import __doc__ as deploy_doc

    dp = sub.add_parser(
        "deploy",
        help="register the nightly flow on a Prefect work pool, one deployment per robot, for "
        "`prefect worker start --pool NAME` on any machine",
        description="Register the nightly flow on a Prefect work pool (PREFECT_API_URL must "
        "point at a running server): one deployment per robot, each firing runs that robot's "
        "next unfinished day.",
        epilog=deploy_doc,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    dp.add_argument(
        "--pool",
        type=prefect_name,
        required=True,
        help="the work pool (created as a process pool when missing)",
    )
    dp.add_argument(
        "--robots",
        type=ROBOTS,
        default=None,
        metavar="N",
        help="deploy robots robot-0 ... robot-(N-1), one deployment each (default: the one "
        "robot of --robot-id)",
    )
    add_nightly(dp)
    dp.set_defaults(func=cmd_deploy)


# Each subcommand's options, in the order `vlmvac --help` lists them.
COMMANDS = (
    _demo,
    _reproduce,
    _pretrain,
    _backfill,
    _fleet,
    _day,
    _cluster_eval,
    _predict,
    _export,
    _report,
    _migrate,
    _sql,
    _serve,
    _deploy,
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser for every subcommand."""
    p = Parser(
        prog="vlmvac",
        description="VLM-Vac: a robot vacuum's detector that learns on the job from a VLM teacher, "
        "with language-based replay. Each operating day is a Prefect flow; data lives in Parquet "
        "files under --storage, queryable with DuckDB.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("\n", 1)[1],
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in COMMANDS:
        add(sub)
    for command in sub.choices.values():
        add_verbosity(command)
        document_bounds(command)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `vlmvac` console script."""
    args = build_parser().parse_args(argv)
    checked_config(args)  # every name and range, before anything is written
    args.progress = configure(args)  # before prefect is imported
    if threading.current_thread() is threading.main_thread() and args.command not in _NO_CHILDREN:
        from .reaper import start_reaper
        from .serve import reap_on_signal

        reap_on_signal()
        start_reaper()  # and after SIGKILL, which no handler sees
    for name in ("prefect.task_runs", "prefect.flow_runs"):
        logging.getLogger(name).addFilter(no_traceback)
    try:
        return args.func(args)
    except (UsageError, StorageError) as e:  # bad input: a typo, a missing run or day
        print(f"vlmvac {args.command}: {escape_controls(str(e).strip(chr(39)))}", file=sys.stderr)
        return 2
    except Exception as e:
        if isinstance(e, ClearError):
            print(f"vlmvac {args.command}: {escape_controls(str(e))}", file=sys.stderr)
            return 1
        late = late_server(e)
        if late:
            print(f"vlmvac {args.command}: {late}", file=sys.stderr)
            return 1
        if not no_space(e):
            raise
        storage = getattr(args, "storage", None) or getattr(args.config, "storage", "?")
        print(
            f"vlmvac {args.command}: no space left on the storage {storage}: nothing was "
            "half-written; free some space and run again",
            file=sys.stderr,
        )
        return 1


# Commands that start no process (no Prefect server, no Dask worker): no watchdog to start.
_NO_CHILDREN = ("sql", "report", "migrate")

if __name__ == "__main__":
    raise SystemExit(main())
