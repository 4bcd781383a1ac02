"""The content of the Prefect artifacts, as plain data and markdown (Prefect is called in `flows`).

Per day: the day's metrics row as a table, and a markdown page with Table I so far, the day's
query share and cost and the F1, energy and query plots as data: URIs (image artifacts take only
URLs). Per backfill: the whole Table I.
"""

from __future__ import annotations

import math
import re

from vlmvac.analysis import figures, load, report
from vlmvac.analysis.table1 import TableOne, cell
from vlmvac.storage import StoragePath

DAY_COLUMNS = (
    "run_id",
    "method",
    "seed",
    "day",
    "room",
    "f1",
    "precision",
    "recall",
    "f1_teacher",
    "f1_paper",
    "frames",
    "queries",
    "audits",
    "deferred",
    "ungrounded",
    "failed",
    "train_samples",
    "train_sample_steps",
    "train_seconds",
    "energy_j",
    "energy_source",
    "wall_seconds",
)
PLOTS = {"f1": "F1 per day", "energy": "training energy per day", "queries": "query share per day"}
PLOT_DPI = 72  # small PNGs: a day's page stays well under 200 kB
# Table I's columns on a page of the Prefect UI: fewer than the full table, so it fits.
MARKDOWN_COLUMNS = (
    "method",
    "seeds",
    "days",
    "f1",
    "f1_paper",
    "f1_reported",
    "energy_j_per_day",
    "query_pct",
    "forgetting",
    "holdout_f1",
)


def artifact_key(*parts: object) -> str:
    """A Prefect artifact key from parts: lowercase letters, digits and single dashes."""
    text = "-".join(str(p) for p in parts).lower()
    return re.sub(r"-+", "-", re.sub(r"[^a-z0-9-]", "-", text)).strip("-") or "vlmvac"


def day_keys(run_id: str, day: int) -> dict[str, str]:
    """The keys of a day's table and markdown artifacts."""
    return {
        "table": artifact_key(run_id, "day", day, "metrics"),
        "markdown": artifact_key(run_id, "day", day, "report"),
    }


def _clean(v: object) -> object:
    """A JSON-friendly cell: NaN becomes None, floats keep 4 digits."""
    if isinstance(v, float):
        return None if math.isnan(v) else round(v, 4)
    return v


def day_table(row: dict) -> list[dict]:
    """The day's metrics row, in `DAY_COLUMNS`, as a one-row table."""
    return [{k: _clean(row.get(k)) for k in DAY_COLUMNS if k in row}]


def _cell(v: object) -> str:
    """A markdown table cell."""
    return cell(v).replace("|", "\\|")


def markdown_table(header: list[str], rows: list[list]) -> str:
    """A GitHub-flavoured markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_cell(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def table_one_markdown(table: TableOne) -> str:
    """The paper's Table I as markdown: F1 (± std over seeds), energy, queries, forgetting."""
    cols, body = table.grid(MARKDOWN_COLUMNS, joined=True)
    return markdown_table([h for _, h in cols], body)


def _title(table: TableOne) -> str:
    """Table I's heading words: "F1 over days 4-9, mean ± std over seeds"."""
    return f"F1 over days {table.window[0]}-{table.window[1]}, mean ± std over seeds"


def _plots_markdown(rows: list[dict]) -> str:
    """The F1, energy and query plots as markdown images with data: URIs."""
    from vlmvac.analysis.html import data_uri, figure_png

    out = []
    for key, fig in figures.figures(rows, keys=tuple(PLOTS)).items():
        fig.set_dpi(PLOT_DPI)  # savefig's default dpi is the figure's
        out.append(f"![{PLOTS[key]}]({data_uri(figure_png(fig))})")
    return "\n\n".join(out)


def day_markdown(storage: StoragePath | str, row: dict, plots: bool = True) -> str:
    """A day's page: its F1, query share and cost, Table I so far, and the plots so far."""
    rows = load.load_metrics(storage)
    table = load.build_table(storage, rows)
    frames = row.get("frames") or 0
    share = 100.0 * row.get("queries", 0) / frames if frames else float("nan")
    parts = [
        f"# {row['run_id']} day {row['day']}" + (f": {row['room']}" if row.get("room") else ""),
        markdown_table(
            ["F1", "precision", "recall", "F1 vs teacher", "F1 paper-metric"],
            [[row.get(k) for k in ("f1", "precision", "recall", "f1_teacher", "f1_paper")]],
        ),
        "## Query share and cost",
        f"**{row.get('queries', 0)} of {frames} frames** went to the teacher ({_cell(share)} %), "
        f"plus {row.get('audits', 0)} audits; {row.get('deferred', 0)} deferred by the budget; "
        f"{row.get('ungrounded') or 0} answers with no box (not trained on).",
        f"Training: {row.get('train_samples', 0)} samples, "
        f"{row.get('train_sample_steps', 0)} sample-steps, {_cell(row.get('train_seconds'))} s, "
        f"**{_cell(row.get('energy_j'))} J** ({row.get('energy_source', '?')}); the day took "
        f"{_cell(row.get('wall_seconds'))} s.",
        f"## Table I so far ({_title(table)})",
        table_one_markdown(table),
        table.caption(),
    ]
    if plots:
        parts += ["## Per day", _plots_markdown(rows)]
    else:
        parts += [f"Plots off for this run (`--no-plots`): `vlmvac report --storage {storage}`."]
    return "\n\n".join(parts) + "\n"


def final_markdown(storage: StoragePath | str, title: str) -> str:
    """A backfill's page: the whole Table I and the per-day table."""
    rows = load.load_metrics(storage)
    if not rows:
        return f"# {title}\n\nno daily_metrics under {storage}\n"
    table = load.build_table(storage, rows)
    return (
        "\n\n".join(
            [
                f"# {title}",
                f"## Table I ({_title(table)})",
                table_one_markdown(table),
                table.caption(),
                report.budget_line(storage),
                "## Per day (mean over seeds)",
                markdown_table(report.PER_DAY_HEADER, report.per_day_rows(rows)),
            ]
        )
        + "\n"
    )
