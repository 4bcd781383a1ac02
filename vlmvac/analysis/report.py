"""The text report: Table I and the per-day table (and its plots, `figures.py`), from what
`load.py` reads."""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from vlmvac.analysis.figures import plot
from vlmvac.analysis.load import build_table, load_metrics
from vlmvac.analysis.table1 import COLUMNS, TEACHER_COLUMNS, TableOne, cell, mean_std
from vlmvac.printable import escape_controls
from vlmvac.storage import StoragePath, location


def window_words(days: tuple[int, int]) -> str:
    """Table I's title: "mean over days 4-9; +-std across seeds"."""
    return f"mean over days {days[0]}-{days[1]}; +-std across seeds"


def format_table(header: list[str], rows: list[list]) -> str:
    """Aligned plain-text table."""
    cells = [[_fmt(c) for c in r] for r in rows]
    header = [_fmt(h) for h in header]
    widths = [
        max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(header)
    ]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths))
    body = ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in cells]
    return "\n".join([line, "  ".join("-" * w for w in widths), *body])


def _fmt(c) -> str:
    return escape_controls(cell(c))


def table_one(table: TableOne) -> str:
    """The paper's Table I as aligned text: F1 over the window, energy per day, query % per
    3-day block (per third of a run longer than 9 days)."""
    return format_table(*table_one_rows(table))


def table_one_rows(table: TableOne) -> tuple[list[str], list[list]]:
    """Table I's header and rows, each spread's std in a column of its own (see `table_one`)."""
    cols, body = table.grid(COLUMNS, joined=False)
    return [h for _, h in cols], body


PER_DAY_HEADER = [
    "method",
    "day",
    "room",
    "F1",
    "P",
    "R",
    "F1 paper",
    "queried %",
    "trained",
    "sample-steps",
    "train s",
    "energy J",
]


def per_day_rows(rows: list[dict]) -> list[list]:
    """One row (in `PER_DAY_HEADER`'s columns) per method and day, averaged over seeds."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        groups[(r["method"], r["day"])].append(r)
    out = []
    for (method, day), rs in sorted(groups.items()):
        frames = sum(r["frames"] for r in rs)
        out.append(
            [
                method,
                day,
                rs[0]["room"],
                mean_std([r["f1"] for r in rs])[0],
                mean_std([r["precision"] for r in rs])[0],
                mean_std([r["recall"] for r in rs])[0],
                mean_std([r.get("f1_paper") for r in rs])[0],
                100.0 * sum(r["queries"] for r in rs) / frames if frames else float("nan"),
                int(np.mean([r["train_samples"] for r in rs])),
                int(np.mean([r["train_sample_steps"] for r in rs])),
                float(np.mean([r["train_seconds"] for r in rs])),
                float(np.mean([r["energy_j"] for r in rs])),
            ]
        )
    return out


TEACHER_DAY_HEADER = [
    "method",
    "day",
    "teacher F1",
    "teacher box IoU",
    "naming inconsistency",
    "hallucination",
]


def teacher_day_rows(rows: list[dict]) -> list[list]:
    """The teacher's scorecard per method and day (mean over seeds; None where unscored), in
    `TEACHER_DAY_HEADER`'s columns."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        groups[(r["method"], r["day"])].append(r)
    out = []
    for (method, day), rs in sorted(groups.items()):
        vals = [mean_std([r.get(c) for r in rs])[0] for c in TEACHER_COLUMNS]
        out.append([method, day, *(None if np.isnan(v) else v for v in vals)])
    return out


def per_day_table(rows: list[dict]) -> str:
    """One line per method and day, averaged over seeds."""
    return format_table(PER_DAY_HEADER, per_day_rows(rows))


def budget_line(storage: StoragePath | str) -> str:
    """Each method's nightly budget and base, from the registered runs: equal budgets or not."""
    import json

    from vlmvac.pool import Pool

    seen: dict[str, set] = defaultdict(set)
    for r in Pool(storage).read("runs").to_pylist():
        c = json.loads(r["config_json"])
        clock = c.get("max_train_seconds")
        seen[r["method"]].add(
            f"{c.get('epochs')} epochs"
            + (f" or {clock:g} s (a clock: budgets unequal)" if clock else "")
            + f", {c.get('student', 'builtin')} from {c.get('base', 'scratch')} base"
            + f", gate {c.get('ood_gate', 'familiarity')}"
        )
    budgets = {b for v in seen.values() for b in v}
    if len(budgets) == 1:
        return f"budget: every method {budgets.pop()} a night"
    return "budget: " + "; ".join(f"{m}: {' | '.join(sorted(v))}" for m, v in sorted(seen.items()))


def render(storage: StoragePath | str, plots: bool = True) -> str:
    """The full text report (Table I and per-day table); writes plots under storage/report/.

    Raises StorageError when `storage` is missing or not a folder.
    """
    from vlmvac.pool import check_storage

    rows = load_metrics(check_storage(storage))
    if not rows:
        return f"no daily_metrics under {storage}: run `vlmvac backfill` or `vlmvac demo` first"
    table = build_table(storage, rows)
    parts = [
        f"Table I ({window_words(table.window)}). {table.caption()}",
        table_one(table),
        budget_line(storage),
        "",
        "Per day (mean over seeds)",
        per_day_table(rows),
    ]
    if any(r["f1"] is None and r.get("f1_teacher") is not None for r in rows):
        parts += [
            "",
            "note: some runs have no ground truth (real frames): their F1 is only "
            "measured against the teacher's labels (F1 vs teacher), as in the paper.",
        ]
    if plots:
        try:
            paths = plot(rows, location(storage) / "report")
            parts += ["", "plots: " + ", ".join(str(p) for p in paths)]
        except OSError as e:  # read-only storage: the tables still print
            parts += ["", f"plots not written ({type(e).__name__}: {e.strerror or e}); --no-plots"]
    return "\n".join(parts)
