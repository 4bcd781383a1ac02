"""The results of `vlmvac reproduce`, read from its storage once its runs are done.

Table I of the runs, and beyond the paper's world the paired comparisons, F1 by item size and
floor, recall on rare items and the buffer-size sweep. Nothing runs here: the flows run the days,
this reads them.
"""

from __future__ import annotations

from collections.abc import Callable

from vlmvac.analysis import figures, load
from vlmvac.analysis.stats import by_buffer_size, compare
from vlmvac.analysis.table1 import PAPER_WORLD, TableOne
from vlmvac.config import RunConfig
from vlmvac.storage import location


def reproduce_results(
    cfg: RunConfig,
    runs: list[RunConfig],
    sweep: dict[int, list[RunConfig]] | None = None,
    plots: bool = True,
    traits: Callable[[RunConfig], dict] | None = None,
) -> tuple[TableOne, dict]:
    """Table I of `runs` (in `cfg`'s storage and world) and, beyond the paper's world, what the
    JSON output adds: the eval days, paired comparisons, F1 by size and floor, and F1 by buffer
    size over `runs` and the `sweep`'s runs (by buffer size).

    The table's `teacher` is the runs' teacher as their registered configs name it, scored over
    every day of `runs` (days 1 to the last, see `TeacherSummary`). `traits`: what a run's
    backends say of themselves (`pipeline.backends.report_traits`) for a run not yet stored.
    """
    ids = {r.run_id for r in runs}
    # read once: on a bucket each read lists every partition
    every, holdout = load.load_metrics(cfg.storage), load.load_holdout(cfg.storage)
    stored = load.run_setups(cfg.storage)
    # the registered config wins; the config asked for fills what it lacks (or a missing run)
    asked = {r.run_id: {**r.to_dict(), **(traits(r) if traits else {})} for r in runs}
    setups = {i: {**asked[i], **stored.get(i, {})} for i in asked}
    table = TableOne.build(
        [r for r in every if r["run_id"] in ids], holdout=holdout, world=cfg.world, setups=setups
    )
    if cfg.world == PAPER_WORLD:
        return table, {}
    days = table.window
    size = runs[0].buffer_size if runs else cfg.buffer_size
    extra = {"world": cfg.world, "eval_days": list(days), "buffer_size": size}
    extra.update(compare(cfg.storage, runs, days, metrics=every, holdout=holdout))
    groups = {size: runs, **(sweep or {})}
    extra.update(by_buffer_size(cfg.storage, groups, days, metrics=every))
    if plots and len(extra["buffer_sizes"]) > 1:
        extra["buffer_plot"] = str(
            figures.plot_buffer_sizes(extra, location(cfg.storage) / "report")
        )
    return table, extra
