"""The reports' figures: F1, paper-F1, energy and query share per day, and F1 by buffer size,
as matplotlib figures or PNG files (a folder, or objects under an s3:// prefix)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from vlmvac.storage import RemotePath, StoragePath, location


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
