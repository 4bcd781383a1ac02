"""The command line's run options, generated from RunConfig's fields (help, type, default).

Every field a user may set is an option; a bad name or range fails in `checked_config` with one
line naming the valid values (exit status 2), before anything runs.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import typing
from dataclasses import MISSING, fields
from pathlib import Path

from vlmvac.config import ConfigError, RunConfig
from vlmvac.deadline import ascii_key
from vlmvac.printable import escape_controls
from vlmvac.storage import StoragePath, filesystem, is_remote, location


def _backends():
    """The registries' module, imported on first use: it imports every backend (torch among
    them), which `--help`, `sql` and `report` never need."""
    from vlmvac.pipeline import backends

    return backends


# Fields that name one run: commands that run several (--methods x --seeds) set them per run.
PER_RUN = ("method", "seed", "run_id")


class Parser(argparse.ArgumentParser):
    """argparse that reports a bad command line in one line, with exit status 2."""

    def error(self, message: str) -> typing.NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def _field_type(hint: typing.Any) -> type:
    """`int` for `int | None`: what an option's text converts to."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    return args[0] if args else hint


_FIELDS = {f.name: f for f in fields(RunConfig)}
_HINTS = typing.get_type_hints(RunConfig)  # once: evaluating them per option costs 0.1 s a parser


def _add_field(
    p: argparse.ArgumentParser, name: str, default: typing.Any = MISSING, check=None
) -> None:
    """The option of RunConfig field `name`, with the field's help, type and default."""
    f = _FIELDS[name]
    if default is MISSING and name == "storage":
        # a string, so argparse checks it as it checks a given --storage (the driver, the bucket)
        default = os.environ.get("VLMVAC_STORAGE") or "storage"
    if default is MISSING:
        default = f.default_factory() if f.default is MISSING else f.default
    help_ = f.metadata["help"].replace("%", "%%")
    if "(default:" not in help_:
        help_ += f" (default: {default})"
    kind = _field_type(_HINTS[name])
    if kind in (int, float):
        kind = Number.of_field(name)
    elif name == "storage":
        kind = check or storage_root
    p.add_argument(f"--{name.replace('_', '-')}", dest=name, type=kind, default=default, help=help_)


def add_run_options(p: argparse.ArgumentParser, skip: tuple = (), **defaults) -> None:
    """One option per RunConfig field but those in `skip`; main() builds the config from them."""
    names = [name for name in _FIELDS if name not in skip]
    for name in names:
        _add_field(p, name, defaults.get(name, MISSING))
    p.set_defaults(run_fields=names, parser=p)


def add_storage(p: argparse.ArgumentParser, check=None) -> None:
    """The --storage option alone, for commands that read a storage root (`check`ed)."""
    _add_field(p, "storage", check=check)


def add_teacher_profile(p: argparse.ArgumentParser) -> None:
    """--teacher-profile and --teacher-error-scale alone, for cluster-eval's simulated teacher."""
    for name in ("teacher_profile", "teacher_error_scale"):
        f = _FIELDS[name]
        p.add_argument(
            f"--{name.replace('_', '-')}",
            dest=name,
            type=Number.of_field(name) if _HINTS[name] is float else str,
            choices=f.metadata.get("choices"),
            default=f.default,
            help=f.metadata["help"].replace("%", "%%") + f" (default: {f.default})",
        )


def field_help(name: str) -> str:
    """The help of RunConfig field `name`."""
    return _FIELDS[name].metadata["help"]


def config_from(args: argparse.Namespace) -> RunConfig:
    """The run configuration the options describe; ConfigError naming what is wrong."""
    d = {name: getattr(args, name) for name in args.run_fields}
    if getattr(args, "protocol", None):
        # demo/reproduce runs go to STORAGE/NAME; the pretrained base is shared at STORAGE/base
        d["base_dir"] = d["base_dir"] or str(args.storage / "base")
        world = d.get("world", "paper")
        d["storage"] = args.storage / (
            args.protocol if world == "paper" else f"{args.protocol}-{world}"
        )
    return _backends().check(RunConfig.from_dict(d))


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
    keyed = cfg.teacher_base_url or cfg.teacher_api_key_secret or os.environ.get("OPENAI_API_KEY")
    for name in [] if keyed else _backends().key_users(cfg):
        args.parser.error(
            f"argument --{name}: {getattr(cfg, name)} needs a key: set OPENAI_API_KEY, or "
            "--teacher-api-key-secret, or --teacher-base-url for a local server"
        )
    users = _backends().key_users(cfg)
    if "grounder" in users and "teacher" not in users and not cfg.teacher_base_url:
        # never OpenAI's endpoint (and bill) by default for a teacher that asks no endpoint
        args.parser.error(
            f"argument --grounder: {cfg.grounder} asks the teacher's endpoint, which the "
            f"{cfg.teacher} teacher does not have: give --teacher-base-url (e.g. "
            "http://localhost:11434/v1, or https://api.openai.com/v1 for OpenAI's)"
        )
    key = os.environ.get("OPENAI_API_KEY")
    embedder_keyed = _backends().EMBEDDERS.trait(cfg.embedder, "needs_key", False)
    if key and (_backends().key_users(cfg) or embedder_keyed):
        try:
            ascii_key(key, "OPENAI_API_KEY")
        except ValueError as e:
            args.parser.error(str(e))
    # a deployment's or a remote cluster's runs use their own machines' GPUs and weights
    if args.command != "deploy" and not getattr(args, "dask_address", None):
        for name, why in _backends().local_problems(cfg):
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
    for name in _backends().truth_only(cfg):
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
        _backends().check(RunConfig.from_dict({**d, "method": m, "seed": s, "run_id": ""}))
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


def csv_list(s: str, kind: type = str) -> list:
    """The comma-separated values of `s`, each converted by `kind`."""
    return [kind(x.strip()) for x in s.split(",") if x.strip()]


def _shown(x: float) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


class Number:
    """A numeric option's type: an int, or a finite float, from `low` (excluded when `above`)
    to `high`; `span` says which in the option's help (see `document_bounds`)."""

    def __init__(self, kind: type, low: float, high: float, above: bool = False) -> None:
        self.kind, self.low, self.high, self.above = kind, low, high, above

    @classmethod
    def of_field(cls, name: str) -> Number:
        """The bounds of RunConfig field `name` (its `ge` or `gt`, and its `le`)."""
        checks = _FIELDS[name].metadata
        low = checks.get("gt", checks.get("ge"))
        return cls(_field_type(_HINTS[name]), low, checks["le"], above="gt" in checks)

    @property
    def span(self) -> str:
        """The valid values in words, e.g. `1 to 10000` or `above 0, up to 3600`."""
        if self.above:
            return f"above {_shown(self.low)}, up to {_shown(self.high)}"
        return f"{_shown(self.low)} to {_shown(self.high)}"

    def __call__(self, s: str) -> float:
        try:
            x = self.kind(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid {self.kind.__name__} value: {s!r}") from None
        if isinstance(x, float) and not math.isfinite(x):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {s!r}")
        if not (x > self.low if self.above else x >= self.low) or x > self.high:
            low = f"{'>' if self.above else '>='} {_shown(self.low)}"
            raise argparse.ArgumentTypeError(
                f"must be {low} and <= {_shown(self.high)}, got {_shown(x)}"
            )
        return x


class Numbers:
    """Comma-separated numbers, each a `Number`."""

    def __init__(self, number: Number) -> None:
        self.number = number

    def __call__(self, s: str) -> list:
        return csv_list(s, self.number)


def document_bounds(p: argparse.ArgumentParser) -> None:
    """Say each numeric option's bounds at the end of its help."""
    for action in p._actions:
        number = getattr(action.type, "number", action.type)
        if isinstance(number, Number) and action.help and number.span not in action.help:
            each = "each " if number is not action.type else ""
            action.help += f" ({each}{number.span})"


SEED = Number.of_field("seed")
DAY = Number.of_field("days")  # a day of a run, as --days bounds them
SHARE = Number(float, 0.0, 1.0)
WORKERS = Number(int, 1, 256)
ROBOTS = Number(int, 1, 1000)  # a fleet's robots, a work pool's deployments
PORT = Number(int, 1, 65535)


_MEMORY = re.compile(r"\s*\d+(\.\d+)?\s*([kmgt]i?b|b|bytes|%)\s*", re.IGNORECASE)


def memory_size(s: str) -> str:
    """A DuckDB memory size such as 2GB, 512MiB or 80% (of the machine's)."""
    if not _MEMORY.fullmatch(s):
        raise argparse.ArgumentTypeError(f"not a memory size: {s!r}; e.g. 2GB, 512MB, 1GiB")
    return s.strip()


def not_a_file(s: str) -> Path:
    """A folder to write into: missing or a folder, never an existing file."""
    if not s.strip():
        raise argparse.ArgumentTypeError("empty: give a folder")
    path = Path(s)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{path} is a file, not a folder")
    return path


def feature_list(s: str) -> list[str]:
    """cluster-eval's --features: comma-separated names it knows."""
    from vlmvac.analysis.cluster_eval import LANGUAGE_FEATURES

    known = (*LANGUAGE_FEATURES, "student", "colour", "resnet50")
    names = csv_list(s)
    bad = [n for n in names if n not in known]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f"unknown feature(s) {', '.join(bad) or '(none given)'}; choose from {', '.join(known)}"
        )
    return names


def weights_file(s: str) -> Path:
    """A weights file that is there (nothing is downloaded)."""
    path = Path(s).expanduser()
    if not path.is_file():
        raise argparse.ArgumentTypeError(
            f"no file {s} (a weights file here; nothing is downloaded)"
        )
    return path


def storage_root(s: str) -> StoragePath:
    """A storage root: a folder, file://PATH or PROTOCOL://... whose fsspec driver is installed."""
    if not s.strip():
        raise argparse.ArgumentTypeError(
            "empty: give a folder or s3://BUCKET/PREFIX (an unset shell variable?)"
        )
    root = location(s)
    if is_remote(root):
        try:
            filesystem(root.protocol)
        except (ImportError, ValueError) as e:
            raise argparse.ArgumentTypeError(str(e)) from None
        try:
            root.exists()
        except Exception as e:  # credentials, endpoint, permissions: botocore's many kinds
            why = str(e).splitlines()[0] if str(e) else ""
            raise argparse.ArgumentTypeError(
                f"cannot reach {root}: {type(e).__name__}: {why} (check AWS_ENDPOINT_URL and "
                "the AWS credentials)"
            ) from None
    return root


def method_list(s: str) -> list[str]:
    """Comma-separated method names, each one registered."""
    names = csv_list(s)
    bad = [m for m in names if m not in _backends().STRATEGIES]
    if bad:
        raise argparse.ArgumentTypeError(
            f"unknown method(s) {', '.join(bad)}; choose from {', '.join(_backends().STRATEGIES.names())}"
        )
    return names


# --no-plots of the commands that run days: a day's artifact plots cost about 1 s a day here.
NO_PLOTS_HELP = "draw no plots: no PNG files at the end, none in each day's Prefect artifact"


def add_runs(p: argparse.ArgumentParser, seeds: str) -> None:
    """Options of the commands that run several runs side by side."""
    p.add_argument(
        "--seeds",
        type=Numbers(SEED),
        default=csv_list(seeds, int),
        help=f"comma-separated seeds (default: {seeds})",
    )
    p.add_argument("--force", action="store_true", help="redo days that already finished")
    add_workers(p)
    p.add_argument("--no-plots", action="store_true", help=NO_PLOTS_HELP)


# What Prefect refuses in a deployment's or a work pool's name.
_BANNED = "/%&<>"


def prefect_name(s: str) -> str:
    """A deployment or work pool name: printable, not empty, none of Prefect's / % & < >."""
    if not s.strip():
        raise argparse.ArgumentTypeError("empty: give a name")
    if escape_controls(s) != s:
        raise argparse.ArgumentTypeError(
            f"'{escape_controls(s)}' holds a control character: use printable characters"
        )
    banned = sorted(set(s) & set(_BANNED))
    if banned:
        raise argparse.ArgumentTypeError(
            f"{s!r} holds {' '.join(banned)}: a Prefect name cannot hold any of {' '.join(_BANNED)}"
        )
    return s


def port_taken(port: int) -> str | None:
    """Why a Prefect server cannot listen on 127.0.0.1:`port` (another one does?), or None."""
    import socket

    with socket.socket() as sock:
        # as uvicorn binds: only a socket listening there, not one closing, blocks it
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(("127.0.0.1", port))
        except OSError as e:
            return (
                f"127.0.0.1:{port} is taken ({e.strerror or e}; another Prefect server?): give "
                f"another --port, or set PREFECT_API_URL=http://127.0.0.1:{port}/api to use "
                "the server there"
            )
    return None


def check_dask_address(address: str, timeout_s: float = 3.0) -> str | None:
    """Why `address` is not a reachable Dask scheduler (tcp://HOST:PORT), or None when it is."""
    import socket
    from urllib.parse import urlsplit

    try:
        u = urlsplit(address)
        host, port = u.hostname, u.port
    except ValueError as e:
        return f"{address!r} is not an address ({e}); e.g. tcp://10.0.0.5:8786"
    if u.scheme not in ("tcp", "tls") or not host or not port:
        return f"{address!r} is not a Dask scheduler address; e.g. tcp://10.0.0.5:8786"
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return None
    except OSError as e:
        return f"no Dask scheduler answers at {address} ({e.strerror or e})"
