"""How Table I moves as the simulated teacher errs more: replay, random and cumulative at error
scales 0 (the oracle's answers), 0.5x, 1x and 2x of the default profile (docs/teacher.md).

python bench/teacher_sensitivity.py --storage /tmp/sensitivity               # the design below
python bench/teacher_sensitivity.py --scales 0,1 -- --days 3 --epochs 2       # after --: backfill

Each point is `vlmvac backfill` with `--teacher-error-scale S`, in a storage folder of its own,
sharing one pretrained base. The design is fixed here before any measured run: seed 0 (an
evaluation seed, so nothing is tuned on it), 9 days, 135 frames a day and 10 epochs a night (a
smaller equal budget than reproduce's 270 x 30, so the sweep fits a 2-core CPU). Prints one JSON
line per (scale, method): truth F1 and the paper's metric over days 4-9, and the teacher's own
scorecard (its labels' F1 vs truth, box IoU); then writes F1 vs truth against the teacher's F1 as
a PNG.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

SCALES = (0.0, 0.5, 1.0, 2.0)
METHODS = "replay,random,cumulative"
BUDGET = ["--days", "9", "--frames-per-day", "135", "--epochs", "10"]


def run(scale: float, storage: Path, seed: int, workers: int, more: list[str]) -> list[dict]:
    """One error scale through the CLI; a JSON row per method from its Table I."""
    from vlmvac.analysis import load
    from vlmvac.analysis.table1 import EVAL_DAYS, TableOne, teacher_summary

    out = storage / f"scale-{scale:g}"
    cmd = [sys.executable, "-m", "vlmvac_flows.cli", "backfill", "--methods", METHODS, *BUDGET]
    cmd += ["--seeds", str(seed), "--workers", str(workers), "--no-plots", "--storage", str(out)]
    cmd += ["--base-dir", str(storage / "base"), "--teacher-error-scale", str(scale), *more]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    metrics, holdout = load.load_metrics(out), load.load_holdout(out)
    table = TableOne.build(metrics, EVAL_DAYS, holdout).to_json([seed])["methods"]
    wall = round(time.perf_counter() - t0)
    rows = []
    for method, r in table.items():
        teacher = teacher_summary([m for m in metrics if m["method"] == method]).to_json()
        rows.append(
            {
                "scale": scale,
                "method": method,
                "seed": seed,
                "f1": r.get("f1"),
                "f1_paper_metric": r.get("f1_paper_metric"),
                "teacher_f1_vs_truth": teacher.get("f1_vs_truth"),
                "teacher_box_iou_median": teacher.get("box_iou_median"),
                "wall_s": wall,
            }
        )
    return rows


def plot(rows: list[dict], path: Path) -> None:
    """F1 vs truth of each method against the teacher's own F1 vs truth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    # on the diagonal the student knows what its teacher knows; above it, more
    ax.plot([0, 1], [0, 1], ls="--", color="0.6", lw=1, label="student = teacher")
    for method in dict.fromkeys(r["method"] for r in rows):
        pts = sorted(
            (r["teacher_f1_vs_truth"], r["f1"])
            for r in rows
            if r["method"] == method and r["f1"] is not None and r["teacher_f1_vs_truth"]
        )
        ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", label=method)
    ax.set_xlabel("teacher's labels: F1 vs truth")
    ax.set_ylabel("student: F1 vs truth, days 4-9")
    seen = [v for r in rows for v in (r["f1"], r["teacher_f1_vs_truth"]) if v is not None]
    lo = max(0.0, (min(seen, default=0.0) - 0.05) // 0.1 * 0.1)  # the points, not the empty corner
    ax.set_xlim(lo, 1)
    ax.set_ylim(lo, 1)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--storage", type=Path, default=Path("/tmp/vlmvac-sensitivity"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--scales", default=",".join(f"{s:g}" for s in SCALES))
    p.add_argument("more", nargs="*", help="after --: options every backfill gets")
    args = p.parse_args()
    rows = []
    for scale in (float(s) for s in args.scales.split(",")):
        for row in run(scale, args.storage, args.seed, args.workers, args.more):
            print(json.dumps(row), flush=True)
            rows.append(row)
    plot(rows, args.storage / "sensitivity.png")
    print(f"plot: {args.storage / 'sensitivity.png'}", file=sys.stderr)


if __name__ == "__main__":
    main()
