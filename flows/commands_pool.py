"""The commands that read the pool: `sql`, `report` and `migrate`. They import neither Prefect
nor torch, so they answer in well under a second (tests/pool/test_pool_sql_fast.py)."""

from __future__ import annotations

import argparse
import sys

from vlmvac.storage import StoragePath, is_remote

from .terminal import rich_wanted


def print_report(storage, plots: bool) -> None:
    """The text report: rich tables on a terminal, plain text when piped."""
    from vlmvac.analysis import figures, load, report

    if not rich_wanted("table"):
        print(report.render(storage, plots=plots))
        return
    from vlmvac.pool import check_storage

    from .terminal import print_rich_table

    storage = check_storage(storage)
    rows = load.load_metrics(storage)
    if not rows:
        print(report.render(storage, plots=plots))
        return
    table = load.build_table(storage, rows)
    header, body = report.table_one_rows(table)
    print_rich_table(header, body, f"Table I ({report.window_words(table.window)})")
    print(table.caption())
    print(report.budget_line(storage))
    print_rich_table(report.PER_DAY_HEADER, report.per_day_rows(rows), "Per day (mean over seeds)")
    if plots:
        print("plots: " + ", ".join(str(p) for p in figures.plot(rows, storage / "report")))


def cmd_migrate(args: argparse.Namespace) -> int:
    """vlmvac migrate: convert a storage of the layout before robots to the current one."""
    from vlmvac.pool import migrate_layout, old_layout
    from vlmvac.pool.migrate import Migrated, MigrationBusy

    if not is_remote(args.storage) and not args.storage.is_dir():
        print(f"vlmvac migrate: storage {args.storage} is not a folder", file=sys.stderr)
        return 2
    # a storage of the current layout is left as it is, read-only or not: no lock file either
    current = is_remote(args.storage) or not old_layout(args.storage)
    try:
        done = Migrated() if current else migrate_layout(args.storage)
    except MigrationBusy as e:
        print(f"vlmvac migrate: {e}", file=sys.stderr)
        return 1
    except OSError as e:
        print(f"vlmvac migrate: cannot convert {args.storage}: {e}", file=sys.stderr)
        return 1
    moved = done.moved
    print(f"vlmvac migrate: {moved} partition{'' if moved == 1 else 's'} moved to robot-0")
    told = set()
    for old, current in done.kept:
        told.add(str(old.parent.parent))
        print(
            f"vlmvac migrate: left {old}: {current} already holds other rows and is never "
            "overwritten; keep one of the two and move the other out of the pool",
            file=sys.stderr,
        )
    for old in done.damaged:
        told.add(str(old.parent.parent))
        print(f"vlmvac migrate: left {old} (unreadable): move it out of the pool", file=sys.stderr)
    left = old_layout(args.storage)
    for path in left:
        if path not in told:
            print(f"vlmvac migrate: left {path}: move it out of the pool", file=sys.stderr)
    return 1 if left else 0


def cmd_report(args: argparse.Namespace) -> int:
    """vlmvac report: Table I, the per-day table and plots (and the HTML page)."""
    from vlmvac.pool import DamagedPartitionError, StorageError
    from vlmvac.printable import escape_controls

    try:
        storage = _reported(args.storage)
        if storage is None:
            return 1
        print_report(storage, not args.no_plots)
        if args.html:
            from vlmvac.analysis.html import write_html

            print(f"HTML report: {write_html(storage, args.html)}")
    except (StorageError, DamagedPartitionError) as e:
        print(f"vlmvac report: {escape_controls(str(e))}", file=sys.stderr)
        return 2
    return 0


def _reported(storage: StoragePath) -> StoragePath | None:
    """The storage to report: `storage`, or the one folder in it that `demo` or `reproduce`
    wrote runs to (said on stderr); None, with one line on stderr, when there is nothing."""
    from vlmvac.analysis import load
    from vlmvac.pool import StorageError, check_storage
    from vlmvac.printable import escape_controls

    storage = check_storage(storage)
    if load.load_metrics(storage):
        return storage
    inner = load.protocol_folders(storage)
    if len(inner) > 1:
        raise StorageError(
            f"storage {storage} holds no runs of its own but {len(inner)} folders of runs: "
            f"{', '.join(map(str, inner))}; give one as --storage"
        )
    if inner:
        command = inner[0].name.split("-", 1)[0]
        said = (
            f"{storage} holds no runs of its own; reporting {inner[0]}, where `vlmvac {command} "
            f"--storage {storage}` wrote them"
        )
        print(f"vlmvac report: {escape_controls(said)}", file=sys.stderr)
        return inner[0]
    said = f"no daily_metrics under {storage}: nothing to report; run `vlmvac backfill` first"
    print(f"vlmvac report: {escape_controls(said)}", file=sys.stderr)
    return None


def cmd_sql(args: argparse.Namespace) -> int:
    """vlmvac sql: one read-only query over the pool."""
    from vlmvac.pool import (
        TRUNCATED_NOTE,
        ReadOnlyQueryError,
        StorageError,
        format_result,
        query_readonly,
    )
    from vlmvac.printable import escape_controls

    try:
        result = query_readonly(
            args.storage, args.query, args.limit or None, args.timeout or None, args.memory_limit
        )
    except (ReadOnlyQueryError, StorageError) as e:
        print(f"vlmvac sql: {escape_controls(str(e))}", file=sys.stderr)
        return 2
    except Exception as e:  # a user's SQL error is reported, not a traceback
        print(f"vlmvac sql: {type(e).__name__}: {escape_controls(str(e))}", file=sys.stderr)
        return 1
    cols, rows = result
    if rich_wanted(args.format):
        from .terminal import print_rich_table

        print_rich_table(list(cols), [list(r) for r in rows])
        if result.truncated:
            print(f"{len(rows)} rows, {TRUNCATED_NOTE}")
        return 0
    print(format_result(cols, rows, args.format, truncated=result.truncated))
    if result.truncated and args.format != "table":
        print(f"vlmvac sql: {len(rows)} rows, {TRUNCATED_NOTE}", file=sys.stderr)
    return 0
