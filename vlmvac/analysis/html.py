"""`vlmvac report --html`: one self-contained HTML page (inline CSS, every image a data: URI).

Table I with mean +- std and the paper's numbers, the per-day table, the per-day plots, a
forgetting heatmap per run and per-cluster galleries of each run's latest replay buffer with the
teacher's answers and boxes. Nothing on the page is fetched: it opens offline from a file.
"""

from __future__ import annotations

import base64
import datetime as dt
import html
import io
from collections import Counter, defaultdict
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from vlmvac.analysis import figures, load, report
from vlmvac.analysis.forgetting import accuracy_matrix, forgetting_by_run
from vlmvac.analysis.table1 import COLUMNS, EVAL_DAYS, TableOne, cell
from vlmvac.storage import StoragePath, location

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from vlmvac.pool import Pool

THUMB_PX = 96
PER_CLUSTER = 4
PER_RUN = 60
_AVOID_RGB, _SUCK_RGB = (230, 40, 40), (40, 200, 60)  # tools/draw.draw_detections' colours
# The classes of Table I's cells that are styled (and found by tests) apart.
_CLASSES = {"method": "method", "f1": "num f1", "f1_paper": "num f1-paper", "f1_reported": "paper"}

_CSS = """
body{font:14px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,Helvetica,Arial,sans-serif;
 margin:0;color:#1d2430;background:#f6f7f9}
main{max-width:1360px;margin:0 auto;padding:16px 24px 48px}
h1{font-size:22px;margin:8px 0 2px}h2{font-size:18px;margin:28px 0 6px;border-bottom:1px solid
 #d5d9e0;padding-bottom:4px}h3{font-size:15px;margin:18px 0 6px}h4{font-size:13px;margin:10px 0 4px}
.meta,.note,figcaption{color:#5b6473;font-size:12px}
nav a{margin-right:14px}
table{border-collapse:collapse;background:#fff;margin:6px 0;font-variant-numeric:tabular-nums}
.scroll{overflow-x:auto}
th,td{border:1px solid #dde1e7;padding:3px 7px;white-space:nowrap;font-size:13px}
th{background:#eef1f5;font-weight:600;text-align:center;white-space:normal}td.num{text-align:right}
tbody tr:nth-child(even){background:#fafbfc}td.f1{font-weight:600}
.heat,.gallery{display:flex;flex-wrap:wrap;gap:10px}
.plots{display:grid;grid-template-columns:repeat(auto-fill,minmax(320px,1fr));gap:10px}
.plots img{width:100%;box-sizing:border-box;background:#fff;border:1px solid #dde1e7}
.heat figure{margin:0;background:#fff;border:1px solid #dde1e7;padding:4px}
.clusters{display:flex;flex-wrap:wrap;gap:8px;align-items:flex-start}
.cluster{background:#fff;border:1px solid #dde1e7;padding:2px 6px 6px;box-sizing:border-box}
.cluster h4{margin:4px 0 0}.cluster p.note{margin:0 0 4px;white-space:nowrap;overflow:hidden;
 text-overflow:ellipsis}.gallery{gap:6px}.gallery figure{margin:0}.gallery img{display:block}
.gallery figcaption{word-wrap:break-word;line-height:1.25}
.avoid{color:#c81e1e}.suck{color:#1e9a32}
"""


def _e(text: object) -> str:
    """Text escaped for HTML content and attribute values."""
    return html.escape(str(text), quote=True)


def data_uri(png: bytes) -> str:
    """A data: URI of PNG bytes."""
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def figure_png(fig: Figure) -> bytes:
    """A matplotlib figure as PNG bytes (the figure is closed)."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png")
    finally:
        plt.close(fig)
    return buf.getvalue()


def _td(v: object, cls: str = "") -> str:
    num = isinstance(v, (int, float)) and not isinstance(v, bool)
    classes = " ".join(c for c in (cls, "num" if num else "") if c)
    return f'<td class="{classes}">{_e(cell(v))}</td>' if classes else f"<td>{_e(cell(v))}</td>"


def _table(header: list[str], body: Iterable[str], table_id: str = "") -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    ident = f' id="{_e(table_id)}"' if table_id else ""
    return (
        f'<div class="scroll"><table{ident}><thead><tr>{head}</tr></thead>'
        f"<tbody>{''.join(body)}</tbody></table></div>"
    )


def table_one_html(table: TableOne) -> str:
    """Table I as an HTML table: F1 cells mean ± std across seeds, the paper's F1 beside them."""
    cols, body = table.grid(COLUMNS, joined=True)
    trs = []
    for r, cells in zip(table.rows, body):
        tds = "".join(_td(v, _CLASSES.get(key, "")) for (key, _), v in zip(cols, cells))
        trs.append(f'<tr data-method="{_e(r.method)}">{tds}</tr>')
    return _table([h for _, h in cols], trs, "table-one")


def per_day_html(rows: list[dict]) -> str:
    """The per-day table (mean over seeds) as an HTML table."""
    body = ("<tr>" + "".join(_td(c) for c in r) + "</tr>" for r in report.per_day_rows(rows))
    return _table(report.PER_DAY_HEADER, body, "per-day")


def teacher_day_html(rows: list[dict]) -> str:
    """The teacher's scorecard per method and day (mean over seeds) as an HTML table."""
    body = ("<tr>" + "".join(_td(c) for c in r) + "</tr>" for r in report.teacher_day_rows(rows))
    return _table(report.TEACHER_DAY_HEADER, body, "teacher-per-day")


def heatmap_figure(a: np.ndarray, days: list[int], rooms: list[str], title: str) -> Figure:
    """A day x room heatmap of held-out F1 with the values written in (blank: room not seen)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(
        figsize=(1.6 + 1.1 * len(rooms), 1.0 + 0.32 * len(days)), dpi=100, layout="constrained"
    )
    im = ax.imshow(np.ma.masked_invalid(a), vmin=0.0, vmax=1.0, cmap="viridis", aspect="auto")
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            if np.isfinite(a[i, j]):
                ax.text(
                    j,
                    i,
                    f"{a[i, j]:.2f}",
                    ha="center",
                    va="center",
                    fontsize=8,
                    color="black" if a[i, j] > 0.6 else "white",
                )
    ax.set_xticks(range(len(rooms)), rooms, fontsize=8, rotation=20)
    ax.set_yticks(range(len(days)), [str(d) for d in days], fontsize=8)
    ax.set_ylabel("after day", fontsize=8)
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, shrink=0.8).ax.tick_params(labelsize=7)
    return fig


def heatmaps_html(holdout: list[dict]) -> str:
    """One forgetting heatmap per run, captioned with its forgetting and backward transfer."""
    cl = forgetting_by_run(holdout)
    out = []
    for run in sorted(cl):
        a, rooms = accuracy_matrix(holdout, run)
        days = sorted({r["day"] for r in holdout if r["run_id"] == run})
        png = figure_png(heatmap_figure(a, days, rooms, f"{run}: held-out F1"))
        c = cl[run]
        cap = (
            f"forgetting {cell(c['forgetting'])} · BWT {cell(c['bwt'])} · "
            f"final mean {cell(c['average_accuracy'])}"
        )
        out.append(
            f'<figure><img src="{data_uri(png)}" alt="{_e(run)} forgetting heatmap">'
            f"<figcaption>{_e(cap)}</figcaption></figure>"
        )
    return f'<div class="heat">{"".join(out)}</div>'


def thumbnail(
    image: np.ndarray, boxes: Iterable | None, classes: Iterable | None, px: int = THUMB_PX
) -> bytes:
    """A small palette PNG of an RGB frame with the teacher's boxes: avoid red, suck green."""
    import cv2
    from PIL import Image

    from vlmvac.types import SUCK

    h, w = image.shape[:2]
    scale = px / max(h, w)
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    out = np.ascontiguousarray(cv2.resize(image, size, interpolation=cv2.INTER_AREA))
    b = np.asarray(boxes if boxes is not None else [], np.float64).reshape(-1, 4) * scale
    c = np.asarray(classes if classes is not None else [], np.int64).reshape(-1)
    for box, cls in zip(b, c):
        x0, y0, x1, y1 = (int(round(v)) for v in box)
        x1, y1 = min(x1, size[0]) - 1, min(y1, size[1]) - 1
        colour = _SUCK_RGB if cls == SUCK else _AVOID_RGB
        cv2.rectangle(out, (max(0, x0), max(0, y0)), (max(x0, x1), max(y0, y1)), colour, 1)
    buf = io.BytesIO()
    # A 128-colour octree palette, undithered, keeps a noisy floor at ~4 KB (a quarter of RGB)
    # and, unlike median cut, keeps the colours of small items against a large grey floor.
    pal = Image.fromarray(out).quantize(
        128, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE
    )
    pal.save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def _answer(e: dict) -> str:
    """The teacher's answer in the paper's `item, action, count, floor` form."""
    return ", ".join(cell(e.get(k)) for k in ("item", "action", "count", "floor"))


def latest_buffer(pool: Pool, run_id: str) -> tuple[int | None, list[dict]]:
    """The latest night's buffer of a run, each row with the teacher's answer for its frame."""
    days = pool.days(run_id, "buffer")
    if not days:
        return None, []
    day = days[-1]
    buf = pool.read("buffer", run_id=run_id, day=day).to_pylist()
    ids = sorted({r["frame_id"] for r in buf})
    by_key: dict[tuple, dict] = {}
    by_frame: dict[str, dict] = {}
    if ids:
        wanted = set(ids)
        # day order: a later answer for the same frame wins in by_frame
        for e in pool.read("experiences", run_id=run_id).to_pylist():
            if e["status"] != "ok" or e["day"] > day or e["frame_id"] not in wanted:
                continue
            by_key[(e["frame_id"], e["day"])] = e
            by_frame[e["frame_id"]] = e
    for r in buf:
        r["answer"] = by_key.get((r["frame_id"], r["source_day"])) or by_frame.get(r["frame_id"])
    return day, buf


def _figure_html(pool: Pool, r: dict, px: int) -> str:
    e = r["answer"] or {}
    try:
        img = pool.images.get(r["image_sha"])
    except (KeyError, ValueError, OSError) as err:
        return (
            f'<figure style="width:{px}px"><figcaption>{_e(r["frame_id"])}: {_e(err)}'
            "</figcaption></figure>"
        )
    png = thumbnail(img, e.get("boxes"), e.get("classes"), px)
    action = e.get("action") or ""
    cls = action if action in ("avoid", "suck") else ""
    answer = _answer(e) if e else "no teacher answer"
    return (
        f'<figure style="width:{px}px"><img src="{data_uri(png)}" alt="{_e(answer)}" '
        f'title="{_e(r["frame_id"])} (day {_e(r["source_day"])})">'
        f'<figcaption class="{cls}">{_e(answer)}</figcaption></figure>'
    )


def galleries_html(
    pool: Pool,
    runs: list[str],
    per_cluster: int = PER_CLUSTER,
    per_run: int = PER_RUN,
    px: int = THUMB_PX,
) -> str:
    """Per-cluster galleries of each run's latest buffer (by teacher item where unclustered).

    Groups go largest first, at most `per_cluster` thumbnails each and `per_run` in all; the
    groups past that cap are listed by name and size only.
    """
    out = []
    for run in runs:
        day, buf = latest_buffer(pool, run)
        if not buf:
            continue
        clustered = any(r["cluster"] is not None for r in buf)
        groups: dict[object, list[dict]] = defaultdict(list)
        for r in buf:
            item = (r["answer"] or {}).get("item")
            groups[r["cluster"] if clustered else item].append(r)
        how = "by cluster" if clustered else "by the teacher's item (this buffer has no clusters)"
        out.append(
            f'<h3 id="gallery-{_e(run)}">{_e(run)}: buffer after day {_e(day)}</h3>'
            f'<p class="note">{len(buf)} frames in {len(groups)} groups, {_e(how)}; '
            f"at most {per_cluster} shown per group, {per_run} per run; "
            '<span class="avoid">red: avoid</span>, <span class="suck">green: suck</span></p>'
        )
        cards, rest, shown = [], [], 0
        width = per_cluster * (px + 6) + 12
        for key, rs in sorted(groups.items(), key=lambda kv: (-len(kv[1]), str(kv[0]))):
            items = Counter((r["answer"] or {}).get("item") or "?" for r in rs)
            top = ", ".join(f"{it} ×{n}" for it, n in items.most_common(3))
            name = f"cluster {key}" if clustered else f"item {key or '?'}"
            take = min(per_cluster, len(rs), per_run - shown)
            if take <= 0:
                rest.append(f"{name} ({len(rs)})")
                continue
            shown += take
            figs = "".join(_figure_html(pool, r, px) for r in rs[:take])
            cards.append(
                f'<div class="cluster" style="width:{width}px"><h4>{_e(name)} · {len(rs)} frames'
                f'</h4><p class="note">{_e(top)}</p><div class="gallery">{figs}</div></div>'
            )
        out.append(f'<div class="clusters">{"".join(cards)}</div>')
        if rest:
            out.append(f'<p class="note">not shown: {_e(", ".join(rest))}</p>')
    return "".join(out) or '<p class="note">no replay buffer stored yet</p>'


def build_html(
    storage: StoragePath | str,
    per_cluster: int = PER_CLUSTER,
    per_run: int = PER_RUN,
    thumb_px: int = THUMB_PX,
) -> str:
    """The whole report as one HTML document; a page that says so when there is no data."""
    from vlmvac.pool import Pool

    storage = location(storage)
    rows = load.load_metrics(storage)
    now = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    head = (
        '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>VLM-Vac report: {_e(storage.name)}</title><style>{_CSS}</style></head>"
        "<body><main>"
        f'<h1>VLM-Vac report</h1><p class="meta">{_e(storage)} · {_e(now)}</p>'
    )
    if not rows:
        msg = f"no daily_metrics under {storage}: run `vlmvac backfill` or `vlmvac demo` first"
        return head + f'<p id="empty">{_e(msg)}</p></main></body></html>'
    pool = Pool(storage)
    holdout = load.load_holdout(storage)
    table = TableOne.build(rows, holdout=holdout, setups=load.run_setups(storage))
    runs = sorted({r["run_id"] for r in rows})
    days = f"days {table.window[0]}-{table.window[1]}"
    if table.window[0] < EVAL_DAYS[0]:
        days += f" (the runs have not reached day {EVAL_DAYS[0]}; the paper averages days "
        days += f"{EVAL_DAYS[0]}-{EVAL_DAYS[1]})"
    try:
        budget = report.budget_line(storage)
    except (KeyError, ValueError):
        budget = ""
    budget = "" if budget == "budget: " else budget  # no runs registered
    parts = [
        head,
        '<nav><a href="#table-i">Table I</a><a href="#plots">plots</a>'
        '<a href="#per-day-h">per day</a><a href="#forgetting">forgetting</a>'
        '<a href="#galleries">buffers</a></nav>',
        '<h2 id="table-i">Table I</h2>',
        f'<p class="note">Mean over {_e(days)}, ± std across seeds. {_e(table.caption())}.</p>',
        table_one_html(table),
        f'<p class="note">{_e(budget)}</p>' if budget else "",
    ]
    if any(r["f1"] is None and r.get("f1_teacher") is not None for r in rows):
        parts.append(
            '<p class="note">Some runs have no ground truth (real frames): their F1 is only '
            "measured against the teacher's labels, as in the paper.</p>"
        )
    plots = []
    for key, fig in figures.figures(rows).items():
        plots.append(f'<img src="{data_uri(figure_png(fig))}" alt="{_e(key)} per day">')
    parts += ['<h2 id="plots">Per-day plots</h2>', f'<div class="plots">{"".join(plots)}</div>']
    parts += ['<h2 id="per-day-h">Per day (mean over seeds)</h2>', per_day_html(rows)]
    parts += [
        '<h3 id="teacher-h">The teacher\'s labels against the truth, per day</h3>',
        '<p class="note">F1 of its boxes (matched as the student\'s), the median IoU of its avoid '
        "boxes, the share of answers not using the day's usual name for the item, and the share "
        "of clean-floor answers naming something to avoid; - where frames have no truth "
        "(docs/teacher.md).</p>",
        teacher_day_html(rows),
    ]
    parts.append('<h2 id="forgetting">Forgetting: held-out F1 of each room after each night</h2>')
    parts.append(
        heatmaps_html(holdout)
        if holdout
        else '<p class="note">no holdout_metrics (runs with holdout_frames 0)</p>'
    )
    parts += [
        '<h2 id="galleries">Latest replay buffers</h2>',
        '<p class="note">What each run trains on tonight: thumbnails with the teacher\'s answer '
        "(item, action, count, floor) and its boxes.</p>",
        galleries_html(pool, runs, per_cluster, per_run, thumb_px),
        "</main></body></html>",
    ]
    return "".join(parts)


def write_html(storage: StoragePath | str, out: Path, **kwargs) -> Path:
    """Write `build_html(storage)` to out (UTF-8) and return out."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(build_html(storage, **kwargs), encoding="utf-8")
    return out
