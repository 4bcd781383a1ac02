"""`vlmvac demo`'s wall time at an earlier commit and now, in one run: the happy path's bar.

python bench/demo_wall.py --before 01c94be            # the whole demo, once each way
python bench/demo_wall.py --before HEAD~3 --reps 2    # twice each way, alternated
python bench/demo_wall.py --before HEAD --frames-per-day 30 --epochs 1   # a quick look

"before" is `git archive REV` in a temp folder; "after" is this working tree, or `--after REV`. Each side builds
its pretrained base first (untimed: the demo caches it), then runs `python -m flows.cli demo`
piped (no TTY, as in CI) into a fresh storage folder, with a fresh PREFECT_HOME (so Prefect's
temporary server starts on an empty database, as on a new machine or in CI, not on one that has
grown with every run before: `--shared-prefect-home`). The sides alternate which goes first, and
the ratio compares each side's fastest demo. Options it does not know go to both demos.
Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def export(rev: str, dest: Path) -> Path:
    """The tree of `rev` unpacked under dest."""
    dest.mkdir(parents=True)
    tar = dest / "tree.tar"
    subprocess.run(["git", "-C", str(REPO), "archive", "-o", str(tar), rev], check=True)
    out = dest / "tree"
    with tarfile.open(tar) as t:
        t.extractall(out, filter="data")
    return out


def cli(tree: Path, args: list[str], prefect_home: Path | None = None) -> float:
    """Run `python -m flows.cli ARGS` with tree's code first on the path (and Prefect's
    temporary server on a database of its own under prefect_home); seconds it took."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    if prefect_home is not None:
        prefect_home.mkdir(parents=True, exist_ok=True)  # Prefect makes its database, not this
        env["PREFECT_HOME"] = str(prefect_home)
    t0 = time.perf_counter()
    r = subprocess.run(
        [sys.executable, "-m", "flows.cli", *args],
        cwd=tree,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    if r.returncode:
        sys.exit(f"{tree}: vlmvac {' '.join(args)} failed ({r.returncode}):\n{r.stdout[-3000:]}")
    return time.perf_counter() - t0


def _pretrain_options(extra: list[str]) -> list[str]:
    """The demo options `vlmvac pretrain` takes too (not --workers N)."""
    out, skip = [], False
    for arg in extra:
        if skip or arg.startswith("--workers="):
            skip = False
            continue
        if arg == "--workers":
            skip = True
            continue
        out.append(arg)
    return out


def main() -> None:
    """Time the demo both ways and print the ratio after/before."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--before", required=True, help="git revision to compare against")
    p.add_argument("--after", help="git revision to time as 'after' (default: this working tree)")
    p.add_argument("--reps", type=int, default=1)
    p.add_argument(
        "--shared-prefect-home",
        action="store_true",
        help="every demo on this user's PREFECT_HOME (its database grows with every run on the "
        "machine) instead of a fresh one each",
    )
    a, extra = p.parse_known_args()

    tmp = Path(tempfile.mkdtemp(prefix="vlmvac-demo-wall-"))
    trees = {
        "before": export(a.before, tmp / "before"),
        "after": export(a.after, tmp / "after") if a.after else REPO,
    }
    for side, tree in trees.items():  # the bases, untimed
        base = ["--storage", str(tmp / side), "--base-dir", str(tmp / side / "b")]
        cli(tree, ["pretrain", *base, *_pretrain_options(extra)])
    times: dict[str, list[float]] = {"before": [], "after": []}
    for n in range(a.reps):
        for side in ("before", "after") if n % 2 == 0 else ("after", "before"):
            st = tmp / side / f"run-{n}"
            args = ["demo", "--storage", str(st), "--base-dir", str(tmp / side / "b"), *extra]
            home = None if a.shared_prefect_home else st / "prefect-home"
            times[side].append(round(cli(trees[side], args, home), 1))
            print(f"{side} {n}: {times[side][-1]} s", file=sys.stderr)
    ratio = min(times["after"]) / min(times["before"])
    print(
        json.dumps(
            {
                "before": a.before,
                "after": a.after or "working tree",
                "seconds": times,
                "ratio_after_to_before": round(ratio, 4),
                "load_avg_1m": round(os.getloadavg()[0], 2),
                "reps": a.reps,
                "prefect_home": "shared" if a.shared_prefect_home else "fresh per demo",
                "demo_options": extra,
            }
        )
    )


if __name__ == "__main__":
    main()
