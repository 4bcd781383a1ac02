"""The command line's value types: bounded numbers, names, folders, files, addresses.

Each is an argparse `type`: a bad value is an `ArgumentTypeError`, which argparse reports as one
line with exit status 2. `Number.of_field` takes a RunConfig field's bounds.
"""

from __future__ import annotations

import argparse
import math
import re
import typing
from pathlib import Path

from vlmvac.config import option_hints, run_options
from vlmvac.printable import escape_controls
from vlmvac.storage import StoragePath, filesystem, is_remote, location


def backends():
    """The registries' module, imported on first use: it imports every backend (torch among
    them), which `--help`, `sql` and `report` never need."""
    from vlmvac.pipeline import backends

    return backends


class Parser(argparse.ArgumentParser):
    """argparse that reports a bad command line in one line, with exit status 2."""

    def error(self, message: str) -> typing.NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def field_type(hint: typing.Any) -> type:
    """`int` for `int | None`: what an option's text converts to."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    return args[0] if args else hint


FIELDS = {name: f for name, (_, f) in run_options().items()}  # option name -> its field
HINTS = option_hints()  # once: evaluating them per option costs 0.1 s a parser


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
        checks = FIELDS[name].metadata
        low = checks.get("gt", checks.get("ge"))
        return cls(field_type(HINTS[name]), low, checks["le"], above="gt" in checks)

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


def pool_url(s: str) -> StoragePath:
    """`sql`'s --storage: a folder or URL, reached when the query runs (object storage through
    pyarrow's own client, so no fsspec driver is needed)."""
    if not s.strip():
        raise argparse.ArgumentTypeError(
            "empty: give a folder or s3://BUCKET/PREFIX (an unset shell variable?)"
        )
    try:
        return location(s)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def method_list(s: str) -> list[str]:
    """Comma-separated method names, each one registered."""
    names = csv_list(s)
    bad = [m for m in names if m not in backends().STRATEGIES]
    if bad:
        raise argparse.ArgumentTypeError(
            f"unknown method(s) {', '.join(bad)}; choose from {', '.join(backends().STRATEGIES.names())}"
        )
    return names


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
