"""Table I as text, the per-day table and PNG plots, from the `daily_metrics` table."""

from __future__ import annotations

import io
from collections import defaultdict
from pathlib import Path

import numpy as np

from vlmvac.analysis.table1 import COLUMNS, TEACHER_COLUMNS, TableOne, mean_std
from vlmvac.printable import escape_controls
from vlmvac.storage import RemotePath, StoragePath, location


def window_words(days: tuple[int, int]) -> str:
    """Table I's title: "mean over days 4-9; +-std across seeds"."""
    return f"mean over days {days[0]}-{days[1]}; +-std across seeds"


def load_metrics(storage: StoragePath | str) -> list[dict]:
    """Every `daily_metrics` row under the storage root, ordered by method, seed and day."""
    from vlmvac.pool import Pool

    rows = Pool(storage).read("daily_metrics").to_pylist()
    return sorted(rows, key=lambda r: (r["method"], r["seed"], r["day"]))


# The folders `vlmvac demo` and `vlmvac reproduce` write their runs to under --storage (with
# `-WORLD` past the paper's world), beside the pretrained base.
PROTOCOLS = ("demo", "reproduce")


def protocol_folders(storage: StoragePath | str) -> list[StoragePath]:
    """The folders of `storage` that `demo` or `reproduce` wrote runs to, in name order (none on
    object storage: only a local storage is listed)."""
    root = location(storage)
    if isinstance(root, RemotePath) or not root.is_dir():
        return []
    found = []
    for child in sorted(root.iterdir()):
        named = child.name.split("-", 1)[0] in PROTOCOLS
        if named and (child / "pool" / "daily_metrics").is_dir() and load_metrics(child):
            found.append(child)
    return found


def load_holdout(storage: StoragePath | str) -> list[dict]:
    """Every `holdout_metrics` row: each night's student scored on every room seen so far."""
    from vlmvac.pool import Pool

    return Pool(storage).read("holdout_metrics").to_pylist()


def run_setups(storage: StoragePath | str) -> dict[str, dict]:
    """Each registered run's config (the `runs` table's config_json), by run id."""
    import json

    from vlmvac.pool import Pool

    out = {}
    for r in Pool(storage).read("runs").to_pylist():
        try:
            out[r["run_id"]] = json.loads(r["config_json"])
        except (TypeError, ValueError):  # a damaged config names no teacher; the table still shows
            continue
    return out


def build_table(storage: StoragePath | str, rows: list[dict], world: str | None = None) -> TableOne:
    """Table I of `daily_metrics` rows with the storage's holdout scores and run configs."""
    kw = {} if world is None else {"world": world}
    return TableOne.build(rows, holdout=load_holdout(storage), setups=run_setups(storage), **kw)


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
    if c is None:
        return "-"
    if isinstance(c, float):
        return "nan" if np.isnan(c) else f"{c:.3f}" if abs(c) < 100 else f"{c:.0f}"
    return escape_controls(str(c))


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


def figures(rows: list[dict], keys: tuple[str, ...] | None = None) -> dict:
    """Matplotlib figures of F1, paper-F1, energy and query % per day (mean over seeds, std band
    when >1 seed), keyed f1, f1_paper, energy, queries (or only `keys`); the caller closes them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    series = {
        "f1": ("F1 at conf 0.9 (before training)", lambda r: r["f1"]),
        "f1_paper": ("paper's F1 (class-averaged, vs teacher)", lambda r: r.get("f1_paper")),
        "energy": ("training energy per day (J)", lambda r: r["energy_j"]),
        "queries": (
            "frames sent to the teacher (%)",
            lambda r: 100.0 * r["queries"] / max(1, r["frames"]),
        ),
    }
    sources = ",".join(sorted({r["energy_source"] for r in rows}))
    out = {}
    for key, (title, get) in series.items():
        if keys is not None and key not in keys:
            continue
        fig, ax = plt.subplots(figsize=(6, 3.6), dpi=120)
        for method in sorted({r["method"] for r in rows}):
            days = sorted({r["day"] for r in rows if r["method"] == method})
            vals = [
                [
                    get(r)
                    for r in rows
                    if r["method"] == method and r["day"] == d and get(r) is not None
                ]
                for d in days
            ]
            mean = np.array([np.mean(v) if v else np.nan for v in vals])
            std = np.array([np.std(v, ddof=1) if len(v) > 1 else 0.0 for v in vals])
            ax.plot(days, mean, marker="o", label=method)
            ax.fill_between(days, mean - std, mean + std, alpha=0.2)
        ax.set_xlabel("day")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_title(title + (f" [{sources}]" if key == "energy" else ""))
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        out[key] = fig
    return out


def plot(rows: list[dict], out_dir: str | Path | RemotePath) -> list[StoragePath]:
    """PNG plots of F1, paper-F1, energy and query % per day (see `figures`) under out_dir
    (a folder, or an s3:// prefix: each plot one object)."""
    figs = figures(rows)  # selects the Agg backend before pyplot is imported here
    import matplotlib.pyplot as plt

    out_dir = location(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for key, fig in figs.items():
        paths.append(_save(fig, out_dir / f"{key}_per_day.png"))
        plt.close(fig)
    return paths


def _save(fig, path: StoragePath) -> StoragePath:
    """A figure as PNG at path (a file, or one object under an s3:// prefix)."""
    if isinstance(path, RemotePath):
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        path.write_bytes(buf.getvalue())
    else:
        fig.savefig(path)
    return path


def plot_buffer_sizes(sweep: dict, out_dir: str | Path | RemotePath) -> StoragePath:
    """buffer_sizes.png: mean F1 per method against the buffer size, over the eval days and over
    the revisit days (`sweep` holds `buffer_sizes` and `buffer_sizes_revisit`, as JSON)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("buffer_sizes", "all eval days"), ("buffer_sizes_revisit", "revisit days")]
    panels = [(k, t) for k, t in panels if sweep.get(k)]
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.6), dpi=120)
    for ax, (key, title) in zip(np.atleast_1d(axes), panels):
        by_size = {int(b): v for b, v in sweep[key].items()}
        for method in sorted({m for v in by_size.values() for m in v}):
            pts = [(b, v[method]) for b, v in sorted(by_size.items()) if v.get(method) is not None]
            if pts:
                ax.plot(*zip(*pts), marker="o", label=method)
        ax.set_xscale("log")
        ax.set_xticks(sorted(by_size), [str(b) for b in sorted(by_size)])
        ax.minorticks_off()
        ax.set_xlabel("replay buffer (frames)")
        ax.set_ylabel("F1 at conf 0.9")
        ax.set_title(f"F1 by buffer size, {title}")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    out_dir = location(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = _save(fig, out_dir / "buffer_sizes.png")
    plt.close(fig)
    return path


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


def draw_detections(image: np.ndarray, dets, threshold: float = 0.0) -> np.ndarray:
    """A copy of an RGB frame with the boxes at or above threshold drawn: avoid red, suck green."""
    import cv2

    from vlmvac.types import CLASS_NAMES, SUCK

    out = np.ascontiguousarray(image.copy())
    for box, score, cls in zip(dets.boxes, dets.scores, dets.classes):
        if score < threshold:
            continue
        colour = (40, 200, 60) if cls == SUCK else (230, 40, 40)
        x0, y0, x1, y1 = (int(round(v)) for v in box)
        cv2.rectangle(out, (x0, y0), (max(x0, x1 - 1), max(y0, y1 - 1)), colour, 1)
        cv2.putText(
            out,
            f"{CLASS_NAMES[cls]} {score:.2f}",
            (x0 + 2, max(9, y0 + 9)),
            cv2.FONT_HERSHEY_PLAIN,
            0.7,
            colour,
            1,
            cv2.LINE_AA,
        )
    return out
