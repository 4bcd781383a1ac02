"""The terminal: one progress display on a TTY, quiet when piped, Prefect's state lines off.

Prefect's console handler shows warnings and errors only unless `-v`; its API handler, so the UI,
still gets every line. Must run before prefect is imported (it reads its logging config then).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager

from tqdm import tqdm

from .progress import Progress


def add_verbosity(p: argparse.ArgumentParser) -> None:
    """-q/--quiet and -v/--verbose."""
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "-q", "--quiet", action="store_true", help="no progress display, Prefect errors only"
    )
    g.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="Prefect's flow and task state lines on the console too (always in the UI)",
    )


def configure(args: argparse.Namespace) -> bool:
    """Set the console's Prefect log level from -q/-v; True when progress bars are drawn."""
    verbose, quiet = getattr(args, "verbose", False), getattr(args, "quiet", False)
    level = "INFO" if verbose else "ERROR" if quiet else "WARNING"
    if verbose or quiet:
        os.environ["PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL"] = level
    else:  # a user's own setting stands
        os.environ.setdefault("PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL", level)
    if "prefect" in sys.modules:  # imported already (in-process callers, tests): set it now
        # only then: importing prefect here would read the logging config before it is set
        from prefect.logging.handlers import PrefectConsoleHandler

        for h in logging.getLogger("prefect").handlers:
            if isinstance(h, PrefectConsoleHandler):
                h.setLevel(os.environ["PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL"])
    return not quiet and sys.stderr.isatty()


@contextmanager
def runs_progress(total: int, enabled: bool, plots: bool = True) -> Iterator[Progress]:
    """The Progress of a backfill: on a terminal, a runs x days bar on stderr (days skipped as
    done count too) and each day's own bars (epochs, teacher queries); `plots`: days draw their
    artifact's plots."""
    if not enabled:
        yield Progress(plots=plots)
        return
    bar = tqdm(total=total, desc="run-days", unit="day", position=0, dynamic_ncols=True)

    def listen(run_id: str, day: int, row: dict | None) -> None:
        f1 = row.get("f1") if row else None
        bar.set_postfix_str(f"{run_id} day {day}" + (f" F1 {f1:.3f}" if f1 is not None else ""))
        bar.update(1)

    try:
        yield Progress(bars=True, listeners=[listen], plots=plots)
    finally:
        bar.close()


@contextmanager
def fleet_progress(
    robots: dict[str, str], days: int, enabled: bool, plots: bool = True
) -> Iterator[Progress]:
    """The Progress of a fleet: on a terminal, one bar per robot (its runs x days) on stderr;
    `robots` maps run id to robot; `plots`: days draw their artifact's plots."""
    if not enabled:
        yield Progress(plots=plots)
        return
    per = Counter(robots.values())
    bars = {
        robot: tqdm(total=n * days, desc=robot, unit="day", position=i, dynamic_ncols=True)
        for i, (robot, n) in enumerate(per.items())
    }

    def listen(run_id: str, day: int, row: dict | None) -> None:
        bar = bars.get(robots.get(run_id, ""))
        if bar is None:
            return
        f1 = row.get("f1") if row else None
        note = f" F1 {f1:.3f}" if f1 is not None else " (done before)" if row is None else ""
        bar.set_postfix_str(f"{run_id} day {day}{note}")
        bar.update(1)

    try:
        yield Progress(listeners=[listen], plots=plots)
    finally:
        for bar in bars.values():
            bar.close()


def rich_wanted(fmt: str) -> bool:
    """Rich tables for the `table` format on a terminal; plain text when piped or asked."""
    return fmt == "table" and sys.stdout.isatty() and os.environ.get("TERM") != "dumb"


def print_rich_table(header: list[str], rows: list[list], title: str = "") -> None:
    """One rich table on stdout; numbers right-aligned, as the plain tables print them."""
    # deferred: rich and the report's formatting take ~1 s, and only tables on a terminal use them
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    from vlmvac.analysis.report import _fmt

    t = Table(title=title or None, title_justify="left", header_style="bold")
    for i, h in enumerate(header):
        numeric = rows and all(isinstance(r[i], (int, float)) or r[i] is None for r in rows)
        # the first column names the row (method, run): never wrapped
        t.add_column(Text(_fmt(h)), justify="right" if numeric else "left", no_wrap=i == 0)
    for r in rows:
        t.add_row(*(Text(_fmt(c)) for c in r))  # Text: a value's [red] is not markup
    Console().print(t)
