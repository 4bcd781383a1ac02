"""The command line's run options, generated from RunConfig's fields (help, type, default).

Every field a user may set is an option; a bad name or range fails in `checked_config` with one
line naming the valid values (exit status 2), before anything runs.
"""

from __future__ import annotations

import argparse
import os
import typing
from dataclasses import MISSING
from pathlib import Path

from vlmvac.config import DEFAULT_WORLD, ConfigError, RunConfig
from vlmvac.deadline import ascii_key

from .argtypes import (
    DAY,
    FIELDS,
    HINTS,
    SEED,
    WORKERS,
    Number,
    Numbers,
    backends,
    check_dask_address,
    csv_list,
    field_type,
    method_list,
    port_taken,
    storage_root,
)

# Fields that name one run: commands that run several (--methods x --seeds) set them per run.
PER_RUN = ("method", "seed", "run_id")


def _add_field(
    p: argparse.ArgumentParser, name: str, default: typing.Any = MISSING, check=None
) -> None:
    """The option of RunConfig field `name`, with the field's help, type and default."""
    f = FIELDS[name]
    if default is MISSING and name == "storage":
        # a string, so argparse checks it as it checks a given --storage (the driver, the bucket)
        default = os.environ.get("VLMVAC_STORAGE") or "storage"
    if default is MISSING:
        default = f.default_factory() if f.default is MISSING else f.default
    help_ = f.metadata["help"].replace("%", "%%")
    if "(default:" not in help_:
        help_ += f" (default: {default})"
    kind = field_type(HINTS[name])
    if kind in (int, float):
        kind = Number.of_field(name)
    elif name == "storage":
        kind = check or storage_root
    p.add_argument(f"--{name.replace('_', '-')}", dest=name, type=kind, default=default, help=help_)


def add_run_options(p: argparse.ArgumentParser, skip: tuple = (), **defaults) -> None:
    """One option per RunConfig field but those in `skip`; main() builds the config from them."""
    names = [name for name in FIELDS if name not in skip]
    for name in names:
        _add_field(p, name, defaults.get(name, MISSING))
    p.set_defaults(run_fields=names, parser=p)


def add_storage(p: argparse.ArgumentParser, check=None) -> None:
    """The --storage option alone, for commands that read a storage root (`check`ed)."""
    _add_field(p, "storage", check=check)


def add_teacher_profile(p: argparse.ArgumentParser) -> None:
    """--teacher-profile and --teacher-error-scale alone, for cluster-eval's simulated teacher."""
    for name in ("teacher_profile", "teacher_error_scale"):
        f = FIELDS[name]
        p.add_argument(
            f"--{name.replace('_', '-')}",
            dest=name,
            type=Number.of_field(name) if HINTS[name] is float else str,
            choices=f.metadata.get("choices"),
            default=f.default,
            help=f.metadata["help"].replace("%", "%%") + f" (default: {f.default})",
        )


def field_help(name: str) -> str:
    """The help of RunConfig field `name`."""
    return FIELDS[name].metadata["help"]


def config_from(args: argparse.Namespace) -> RunConfig:
    """The run configuration the options describe; ConfigError naming what is wrong."""
    d = {name: getattr(args, name) for name in args.run_fields}
    if getattr(args, "protocol", None):
        # demo/reproduce runs go to STORAGE/NAME; the pretrained base is shared at STORAGE/base
        d["base_dir"] = d["base_dir"] or str(args.storage / "base")
        world = d.get("world", DEFAULT_WORLD)
        d["storage"] = args.storage / (
            args.protocol if world == DEFAULT_WORLD else f"{args.protocol}-{world}"
        )
    return backends().check(RunConfig.from_dict(d))


def checked_config(args: argparse.Namespace) -> None:
    """Set `args.config` for a command that runs days; a bad option exits as argparse does."""
    if not getattr(args, "run_fields", None):
        return
    from vlmvac.pipeline.runs import RunConfigChanged
    from vlmvac.pool import DamagedPartitionError, StorageError
    from vlmvac.sources import FrameSourceError, make_source

    try:
        cfg = args.config = config_from(args)
        source = make_source(cfg.source)  # a frame folder that is not there fails now too
    except ConfigError as e:
        args.parser.error(f"argument --{e.field.replace('_', '-')}: {e}")
    except FrameSourceError as e:
        args.parser.error(f"argument --source: {e}")
    if not source.has_truth:
        _check_truth(args, cfg)
    weights = cfg.student_weights
    if weights and "://" not in weights and not Path(weights).is_file():  # a URL: fetched later
        args.parser.error(
            f"argument --student-weights: no file {weights} (a .pt file to start from)"
        )
    if cfg.storage.exists() and not cfg.storage.is_dir():
        args.parser.error(f"argument --storage: {cfg.storage} is a file, not a folder")
    keyed = cfg.endpoint.base_url or cfg.endpoint.api_key_secret or os.environ.get("OPENAI_API_KEY")
    for name in [] if keyed else backends().key_users(cfg):
        args.parser.error(
            f"argument --{name}: {getattr(cfg, name)} needs a key: set OPENAI_API_KEY, or "
            "--teacher-api-key-secret, or --teacher-base-url for a local server"
        )
    users = backends().key_users(cfg)
    if "grounder" in users and "teacher" not in users and not cfg.endpoint.base_url:
        # never OpenAI's endpoint (and bill) by default for a teacher that asks no endpoint
        args.parser.error(
            f"argument --grounder: {cfg.grounder} asks the teacher's endpoint, which the "
            f"{cfg.teacher} teacher does not have: give --teacher-base-url (e.g. "
            "http://localhost:11434/v1, or https://api.openai.com/v1 for OpenAI's)"
        )
    key = os.environ.get("OPENAI_API_KEY")
    embedder_keyed = backends().EMBEDDERS.trait(cfg.embedder, "needs_key", False)
    if key and (backends().key_users(cfg) or embedder_keyed):
        try:
            ascii_key(key, "OPENAI_API_KEY")
        except ValueError as e:
            args.parser.error(str(e))
    # a deployment's or a remote cluster's runs use their own machines' GPUs and weights
    if args.command != "deploy" and not getattr(args, "dask_address", None):
        for name, why in backends().local_problems(cfg):
            args.parser.error(f"argument --{name.replace('_', '-')}: {why}")
    if getattr(args, "port", None) and not args.no_server and not os.environ.get("PREFECT_API_URL"):
        why = port_taken(args.port)
        if why:
            args.parser.error(f"argument --port: {why}")
    if hasattr(args, "cron"):
        _check_cron(args)
    if getattr(args, "dask_address", None):
        why = check_dask_address(args.dask_address)
        if why:
            args.parser.error(f"argument --dask-address: {why}")
    try:
        for run in _runs(args, cfg):
            _check_pool(run)  # first: the checks below read the pool
            day = getattr(args, "day", None)
            if not getattr(args, "force", False):  # a backfill's --force redoes every day
                check_unchanged(run, day)
            if day is not None:
                _check_day(args, run)
    except ConfigError as e:  # a run of --methods x --seeds
        plural = {"seed": "seeds", "method": "methods"}
        option = plural[e.field] if hasattr(args, plural.get(e.field, "-")) else e.field
        args.parser.error(f"argument --{option.replace('_', '-')}: {e}")
    except RunConfigChanged as e:
        args.parser.error(str(e))
    except (StorageError, DamagedPartitionError) as e:
        args.parser.error(f"argument --storage: {e}")


def _check_truth(args: argparse.Namespace, cfg: RunConfig) -> None:
    """A backend that answers from the world's ground truth cannot run on real frames."""
    fix = {
        "teacher": "use --teacher openai (an OpenAI-compatible endpoint)",
        "grounder": "use --grounder vlm (with --teacher openai), owlvit or owlv2",
    }
    for name in backends().truth_only(cfg):
        args.parser.error(
            f"argument --{name}: the {getattr(cfg, name)} {name} answers from the synthetic "
            f"world's ground truth, which {cfg.source} frames do not have; {fix[name]}"
        )


def _check_pool(cfg: RunConfig) -> None:
    """DamagedPartitionError when a pool file of the run (which its days read) is damaged."""
    from vlmvac.pool import check_partitions

    if cfg.storage.is_dir():
        check_partitions(cfg.storage, cfg.run_id)


def _runs(args: argparse.Namespace, cfg: RunConfig) -> list[RunConfig]:
    """The runs a command will run: one, --methods x --seeds, or a fleet's robots x --methods."""
    methods, seeds = getattr(args, "methods", None), getattr(args, "seeds", None)
    if getattr(args, "robots", None) is not None:
        from vlmvac.pipeline.runs import fleet_runs

        if methods is not None and not methods:
            args.parser.error("argument --methods: give at least one method")
        return fleet_runs(cfg.to_dict(), args.robots, methods or [cfg.method])
    if methods is None and seeds is None:
        return [cfg]
    if methods is not None and not methods:
        args.parser.error("argument --methods: give at least one method")
    if seeds is not None and not seeds:
        args.parser.error("argument --seeds: give at least one seed")
    d = cfg.to_dict()
    return [
        backends().check(RunConfig.from_dict({**d, "method": m, "seed": s, "run_id": ""}))
        for s in seeds or [cfg.seed]
        for m in methods or [cfg.method]
    ]


def check_unchanged(cfg: RunConfig, day: int | None = None) -> None:
    """RunConfigChanged when the run's finished days (other than `day`) ran under other settings
    (see vlmvac.pipeline.runs)."""
    from vlmvac.pipeline.runs import check_unchanged as check

    if cfg.storage.is_dir():
        check(cfg, day=day)


def _check_day(args: argparse.Namespace, cfg: RunConfig) -> None:
    """--day (from 1) must be 1, or follow a finished day of the run."""
    from vlmvac.pipeline.runs import day_done, next_day

    day = args.day
    if day > 1 and not (cfg.storage.is_dir() and day_done(cfg, day - 1)):
        nxt = next_day(cfg) if cfg.storage.is_dir() else 1
        args.parser.error(
            f"argument --day: day {day - 1} of run {cfg.run_id} is not done; run day {nxt} first"
        )


def _check_cron(args: argparse.Namespace) -> None:
    """--cron must parse as a cron schedule (checked as Prefect will, without starting it)."""
    from prefect.client.schemas.schedules import CronSchedule

    try:
        CronSchedule(cron=args.cron)
    except ValueError:
        args.parser.error(
            f"argument --cron: {args.cron!r} is not a cron schedule, e.g. '0 2 * * *'"
        )


def add_workers(p: argparse.ArgumentParser) -> None:
    """--workers: how many runs go side by side."""
    default = min(2, os.cpu_count() or 1)
    p.add_argument(
        "--workers",
        type=WORKERS,
        default=default,
        help="runs (method x seed) side by side; with --threads 0 each trains on its share of "
        f"the cores, and a run left alone on all of them (default: {default}, one per core up "
        "to 2)",
    )


# --no-plots of the commands that run days: a day's artifact plots cost about 1 s a day here.
NO_PLOTS_HELP = "draw no plots: no PNG files at the end, none in each day's Prefect artifact"


def add_force(p: argparse.ArgumentParser) -> None:
    """--force: the commands that skip finished days."""
    p.add_argument("--force", action="store_true", help="redo days that already finished")


def add_no_plots(p: argparse.ArgumentParser, help: str = NO_PLOTS_HELP) -> None:
    """--no-plots: the commands that draw."""
    p.add_argument("--no-plots", action="store_true", help=help)


def add_methods(p: argparse.ArgumentParser, default: tuple[str, ...]) -> None:
    """--methods: the replay strategies a command runs, each a run of its own."""
    p.add_argument(
        "--methods",
        type=method_list,
        default=list(default),
        help=f"comma-separated; {field_help('method')} (default: {','.join(default)})",
    )


def add_format(
    p: argparse.ArgumentParser, choices: tuple[str, ...], help: str = "output format"
) -> None:
    """--format: how a command prints (or writes) what it made; the first choice by default."""
    p.add_argument(
        "--format", choices=choices, default=choices[0], help=f"{help} (default: {choices[0]})"
    )


def add_cron(p: argparse.ArgumentParser) -> None:
    """--cron: when a nightly deployment fires (checked in `checked_config`)."""
    p.add_argument(
        "--cron", default="0 2 * * *", help="cron schedule, UTC (default: '0 2 * * *', 02:00)"
    )


def add_nightly(p: argparse.ArgumentParser) -> None:
    """What `serve` and `deploy` share: --cron, --last-day and every run option but --days."""
    add_cron(p)
    p.add_argument(
        "--last-day",
        type=DAY,
        default=None,
        metavar="N",
        help="stop after day N: once it is done a firing runs nothing (default: no last day, "
        "a night every firing)",
    )
    add_run_options(p, skip=("days",))


def add_runs(p: argparse.ArgumentParser, seeds: str, methods: tuple[str, ...]) -> None:
    """Options of the commands that run several runs side by side."""
    add_methods(p, methods)
    p.add_argument(
        "--seeds",
        type=Numbers(SEED),
        default=csv_list(seeds, int),
        help=f"comma-separated seeds (default: {seeds})",
    )
    add_force(p)
    add_workers(p)
    add_no_plots(p)
