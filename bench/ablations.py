"""Ablations of the paper's protocol: what each of our choices is worth, one seed, 9 days.

python bench/ablations.py --storage /tmp/ablations                 # every ablation below
python bench/ablations.py --only gate-none,scratch --seed 1
python bench/ablations.py --only gate-none -- --days 3 --epochs 2   # options after -- go to backfill

Each ablation is `vlmvac backfill` with one option changed from the protocol's defaults (30
epochs a night, pretrained base, familiarity in the gate), in a storage folder of its own; the
pretrained base is shared. Prints one JSON line per ablation: per method, truth F1 and the paper's
F1 over days 4-9, sample-steps and the query share per 3-day block. Equal epochs, so the results
do not depend on the machine's speed; the wall time printed does.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ABLATIONS = {
    "protocol": ("replay,naive,cumulative", []),
    "gate-none": ("replay,naive", ["--ood-gate", "none"]),
    "scratch": ("replay,cumulative", ["--base", "scratch"]),
    "epochs-8": ("replay,naive,cumulative", ["--epochs", "8"]),
    "epochs-20": ("replay,cumulative", ["--epochs", "20"]),
}


def run(name: str, storage: Path, seed: int, workers: int, more: list[str] = ()) -> dict:
    """One ablation through the CLI; its Table I from the pool."""
    from vlmvac.analysis import load
    from vlmvac.analysis.table1 import EVAL_DAYS, TableOne

    methods, extra = ABLATIONS[name]
    out = storage / name
    cmd = [
        sys.executable,
        "-m",
        "vlmvac_flows.cli",
        "backfill",
        "--days",
        "9",
        "--methods",
        methods,
    ]
    cmd += ["--seeds", str(seed), "--workers", str(workers), "--no-plots", "--storage", str(out)]
    cmd += ["--base-dir", str(storage / "base"), *extra, *more]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    metrics, holdout = load.load_metrics(out), load.load_holdout(out)
    world = _world([*extra, *more])
    table = TableOne.build(metrics, EVAL_DAYS, holdout, world).to_json([seed])["methods"]
    return {"ablation": name, "options": extra, "seed": seed, "methods": table,
            "wall_s": round(time.perf_counter() - t0)}  # fmt: skip


def _world(options: list[str]) -> str:
    """The --world the backfill options name (the paper's by default)."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--world", default="paper")
    return p.parse_known_args(options)[0].world


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--storage", type=Path, default=Path("/tmp/vlmvac-ablations"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2)
    # "protocol" is `vlmvac reproduce --seeds 0` again: left out unless asked for
    default = ",".join(a for a in ABLATIONS if a != "protocol")
    p.add_argument("--only", default=default, help="comma-separated ablations")
    p.add_argument("more", nargs="*", help="after --: options every backfill gets (e.g. --days 3)")
    args = p.parse_args()
    for name in args.only.split(","):
        row = run(name.strip(), args.storage, args.seed, args.workers, args.more)
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
