"""Prefect artifacts of days, backfills and fleets: each day's tables, the HTML report's link, and
a backfill's or fleet's progress over its run-days.

The content is built by `vlmvac.analysis.artifacts`; this module only hands it to Prefect. An artifact
that cannot be written is logged, never fails a day whose data is already stored.
"""

from __future__ import annotations

from prefect import get_run_logger
from prefect.artifacts import (
    create_markdown_artifact,
    create_progress_artifact,
    create_table_artifact,
    update_progress_artifact,
)

from vlmvac.analysis.artifacts import (
    artifact_key,
    day_keys,
    day_markdown,
    day_table,
    final_markdown,
)
from vlmvac.config import RunConfig
from vlmvac.storage import is_remote, write_bytes


def publish_day(cfg: RunConfig, row: dict, plots: bool = True) -> None:
    """The day's table and markdown artifacts, keyed by run and day (`plots`: with the plots)."""
    keys, title = day_keys(cfg.run_id, row["day"]), f"{cfg.run_id} day {row['day']}"
    try:
        create_table_artifact(day_table(row), key=keys["table"], description=f"{title}: metrics")
        create_markdown_artifact(
            day_markdown(cfg.storage, row, plots=plots),
            key=keys["markdown"],
            description=f"{title}: F1, query share, cost and Table I so far",
        )
    except Exception as e:  # the day's rows are stored; the UI page is a view of them
        get_run_logger().warning("%s: artifacts not written (%s: %s)", title, type(e).__name__, e)


def publish_html(cfg: RunConfig) -> str:
    """Write the run's storage's HTML report to STORAGE/report/report.html and link it in a
    markdown artifact (`RUN-html-report`); returns where the page is."""
    from vlmvac.analysis.html import build_html  # deferred: loads matplotlib, for --html only

    out = cfg.storage / "report" / "report.html"
    write_bytes(out, build_html(cfg.storage).encode("utf-8"))
    where = link = str(out)
    if not is_remote(out):  # a bucket's page is named by its URL; a file's gets a file: link
        where, link = str(out.resolve()), out.resolve().as_uri()
    create_markdown_artifact(
        f"# {cfg.run_id}: HTML report\n\n[Table I, per-day table, plots, forgetting and tonight's "
        f"buffer]({link}), one self-contained page.\n\n`{where}`\n",
        key=artifact_key(cfg.run_id, "html-report"),
        description=f"{cfg.run_id}: the HTML report after the latest night",
    )
    return where


class ProgressArtifact:
    """A progress artifact over runs x days: a listener of the flow's `Progress`, called once per
    day as it ends (one call at a time)."""

    def __init__(self, name: str, total: int):
        self.name, self.total, self.done = name, max(1, total), 0
        self.key = artifact_key(name, "progress")
        self.id = create_progress_artifact(0.0, key=self.key, description=self._text())

    def _text(self) -> str:
        return f"{self.name}: {self.done} of {self.total} run-days done"

    def __call__(self, run_id: str, day: int, row: dict | None) -> None:
        """One more day of a run ended (row None: it was already done)."""
        self.done += 1
        update_progress_artifact(self.id, 100.0 * self.done / self.total, self._text())

    def finish(self, cfg: RunConfig) -> None:
        """The final markdown artifact with the whole Table I."""
        create_markdown_artifact(
            final_markdown(cfg.storage, self.name),
            key=artifact_key(self.name, "table-one"),
            description=f"{self.name}: Table I",
        )
