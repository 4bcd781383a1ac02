"""The terminal: one progress display on a TTY, quiet when piped, Prefect's state lines off.

Prefect's console handler shows warnings and errors only unless `-v`; its API handler, so the UI,
still gets every line. Must run before prefect is imported (it reads its logging config then).
"""

from __future__ import annotations

import argparse
import logging
import os
import re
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
    """Rich tables on stdout, numbers right-aligned as the plain tables print them; never wider
    than the terminal: headers wrap between words, and columns that still do not fit go on in
    another table below, each beginning with the first column (the row's name)."""
    # deferred: rich and the report's formatting take ~1 s, and only tables on a terminal use them
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    from vlmvac.analysis.report import _fmt

    console = Console()
    heads = [_fmt(h) for h in header]
    cells = [[_fmt(c) for c in r] for r in rows]
    # a column is as wide as its longest cell (a value is never cut) and its header, or, when
    # the table would not fit so, the longest word of its header
    longest = [max([len(r[i]) for r in cells] + [1]) for i in range(len(heads))]
    widths = [max(n, len(h)) for n, h in zip(longest, heads)]
    if _EDGE + sum(w + _PER_COLUMN for w in widths) > console.width:
        words = [header_words(h) for h in heads]
        widths = [max([n] + [len(w) for w in ws]) for n, ws in zip(longest, words)]
        widths = fitting_widths(widths, console.width)
        heads = [wrap_words(ws, w) for ws, w in zip(words, widths)]
    for n, group in enumerate(column_groups(widths, console.width)):
        part = title if n == 0 else f"{title} (continued)" if title else ""
        t = Table(title=part or None, title_justify="left", header_style="bold")
        for i in group:
            numeric = rows and all(isinstance(r[i], (int, float)) or r[i] is None for r in rows)
            justify = "right" if numeric else "left"
            # a value wider than its column (than the terminal) goes on over lines, whole
            t.add_column(Text(heads[i]), justify=justify, width=widths[i], overflow="fold")
        for r in cells:
            t.add_row(*(Text(r[i]) for i in group))  # Text: a value's [red] is not markup
        console.print(t)


# A header breaks between words and after the hyphen of two words ("paper-metric"), never
# inside a word or a range ("d4-9", "+-std").
_AFTER_HYPHEN = re.compile(r"(?<=[A-Za-z]{2}-)(?=[A-Za-z]{2})")


def header_words(header: str) -> list[str]:
    """The pieces a header may break into, in order ("paper-" ends with its hyphen)."""
    return [w for word in header.split() for w in _AFTER_HYPHEN.split(word)]


def wrap_words(words: list[str], width: int) -> str:
    """`words` in lines of at most `width` characters (a longer word alone on its line)."""
    lines: list[str] = []
    for w in words:
        joined = lines[-1] + ("" if lines[-1].endswith("-") else " ") + w if lines else ""
        if lines and len(joined) <= width:
            lines[-1] = joined
        else:
            lines.append(w)
    return "\n".join(lines)


# What a rich table's box draws besides its cells: a rule and a space either side of each column.
_EDGE, _PER_COLUMN = 1, 3


def fitting_widths(widths: list[int], width: int) -> list[int]:
    """`widths` with every column narrow enough to fit `width` characters beside column 0 (which
    begins every table), column 0 taking at most half when the two do not fit."""
    room = max(1, width - _EDGE - _PER_COLUMN)  # a column alone
    if len(widths) < 2:
        return [min(widths[0], room)] if widths else []
    first = widths[0]
    if first + max(widths[1:]) + _PER_COLUMN > room:
        first = min(first, max(1, (room - _PER_COLUMN) // 2))
    rest = max(1, room - _PER_COLUMN - first)
    return [first] + [min(w, rest) for w in widths[1:]]


def column_groups(widths: list[int], width: int) -> list[list[int]]:
    """The columns (indices into `widths`) of each table needed to fit `width` characters: as
    many as fit in each, in order, every table beginning with column 0."""
    if len(widths) < 2:
        return [list(range(len(widths)))]
    groups: list[list[int]] = []
    used = 0
    for i in range(1, len(widths)):
        need = widths[i] + _PER_COLUMN
        if not groups or (used + need > width and len(groups[-1]) > 1):
            groups.append([0])
            used = _EDGE + widths[0] + _PER_COLUMN
        groups[-1].append(i)
        used += need
    return groups
