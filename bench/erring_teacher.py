"""The erring-teacher study (docs/results.md): does the student learn more than its teacher
knows, and do fewer queries follow? Replay at the sensitivity sweep's budget, per variant.

python bench/erring_teacher.py --storage /tmp/erring --seeds 0,1,2 --variant none
python bench/erring_teacher.py --storage /tmp/erring --seeds 0,1,2 --variant agreement
python bench/erring_teacher.py --storage /tmp/erring --summary --seeds 0,1,2   # those seeds' rows

A variant is a name and the backfill options it adds (VARIANTS); each runs in a storage folder
of its own, sharing one pretrained base. Prints one JSON line per (variant, seed): the student's
F1 vs truth over days 4-9, the teacher's label F1 vs truth over the same days, the query share
of days 7-9; `--summary` adds the mean per variant and the paired difference to `none`.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

BUDGET = ["--days", "9", "--frames-per-day", "135", "--epochs", "10", "--methods", "replay"]
VARIANTS = {
    "none": ["--calibration", "labels"],
    "agreement": ["--label-check", "agreement", "--calibration", "labels"],
    "cleanlab": ["--label-check", "cleanlab", "--calibration", "labels"],
    "anchored": ["--calibration", "anchored"],
    "paper-anchored": ["--teacher-profile", "paper", "--calibration", "anchored"],
    "oracle-anchored": ["--teacher-profile", "oracle", "--calibration", "anchored"],
    "paper": ["--teacher-profile", "paper", "--calibration", "labels"],
    "oracle": ["--teacher-profile", "oracle", "--calibration", "labels"],
}
EVAL, LATE = range(4, 10), range(7, 10)


def run(variant: str, storage: Path, seeds: str, workers: int) -> float:
    """One variant's backfill through the CLI; its wall seconds."""
    cmd = [sys.executable, "-m", "vlmvac_flows.cli", "backfill", *BUDGET, "--seeds", seeds]
    cmd += ["--workers", str(workers), "--no-plots", "--storage", str(storage / variant)]
    cmd += ["--base-dir", str(storage / "base"), *VARIANTS[variant]]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def _mean(xs: list) -> float | None:
    xs = [x for x in xs if x is not None]
    return sum(xs) / len(xs) if xs else None


def rows(storage: Path, variant: str) -> list[dict]:
    """One row per seed of a variant's storage."""
    from vlmvac.analysis import load

    metrics = load.load_metrics(storage / variant)
    out = []
    for seed in sorted({m["seed"] for m in metrics}):
        mine = [m for m in metrics if m["seed"] == seed]
        ev = [m for m in mine if m["day"] in EVAL]
        late = [m for m in mine if m["day"] in LATE]
        queries = sum(m["queries"] or 0 for m in late)
        frames = sum(m["frames"] or 0 for m in late)
        out.append(
            {
                "variant": variant,
                "seed": seed,
                "days": len(mine),
                "f1": _mean([m["f1"] for m in ev]),
                "teacher_f1": _mean([m["teacher_f1"] for m in ev]),
                "queries_d7_9": queries / frames if frames else None,
            }
        )
    return out


def summary(storage: Path, seeds: set[int] | None = None) -> None:
    """Every variant's rows, means, and paired differences to `none` on shared seeds (only
    `seeds`, when given)."""
    from vlmvac.analysis.stats import paired_difference

    found = {v: rows(storage, v) for v in VARIANTS if (storage / v).exists()}
    if seeds is not None:
        found = {v: [r for r in rs if r["seed"] in seeds] for v, rs in found.items()}
        found = {v: rs for v, rs in found.items() if rs}
    for v, rs in found.items():
        for r in rs:
            print(json.dumps({k: round(x, 4) if isinstance(x, float) else x for k, x in r.items()}))
        mean = {k: _mean([r[k] for r in rs]) for k in ("f1", "teacher_f1", "queries_d7_9")}
        student = {r["seed"]: r["f1"] for r in rs if r["f1"] is not None}
        teacher = {r["seed"]: r["teacher_f1"] for r in rs if r["teacher_f1"] is not None}
        d = paired_difference(student, teacher) if set(student) & set(teacher) else None
        print(json.dumps({"variant": v, "mean": mean, "student_minus_teacher": d}, default=str))
    base = {r["seed"]: r["f1"] for r in found.get("none", []) if r["f1"] is not None}
    for v, rs in found.items():
        mine = {r["seed"]: r["f1"] for r in rs if r["f1"] is not None}
        if v != "none" and len(set(mine) & set(base)) >= 2:
            d = paired_difference(mine, base)
            print(json.dumps({"variant": v, "minus_none": d}, default=str))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--storage", type=Path, default=Path("/tmp/vlmvac-erring"))
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--variant", choices=list(VARIANTS))
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--summary", action="store_true")
    args = p.parse_args()
    if args.variant:
        wall = run(args.variant, args.storage, args.seeds, args.workers)
        print(f"{args.variant} seeds {args.seeds}: {wall:.0f} s", file=sys.stderr)
    if args.summary or args.variant:
        summary(args.storage, {int(s) for s in args.seeds.split(",")} if args.summary else None)


if __name__ == "__main__":
    main()
