"""Fit `--teacher-profile paper`: the naming knobs' scale at which cluster-eval's language purity
is the paper's 93.11% (GPT-4o's answers on its real frames), on seeds 0-2; seeds 16-19 held out.

    python bench/fit_paper_profile.py --fit        # bisect on seeds 0-2 (prints each step)
    python bench/fit_paper_profile.py --check      # purity at the committed scale, all 7 seeds

Each step runs `run_cluster_eval(features=["language"], teacher_profile="paper")` at the CLI's
defaults (700 frames, 20 clusters, MiniLM) with `PAPER_NAMING_SCALE` set for the step.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

TARGET = 0.9311  # the paper's language-cluster purity
FIT_SEEDS = (0, 1, 2)
HELD_OUT = (16, 17, 18, 19)


def purity(scale: float, seeds: tuple[int, ...]) -> list[float]:
    """Language purity under `paper` with the naming knobs times `scale`, per seed."""
    from vlmvac.analysis.cluster_eval import run_cluster_eval
    from vlmvac.teacher import profile

    profile.PAPER_NAMING_SCALE = scale
    out = []
    for seed in seeds:
        r = run_cluster_eval(seed=seed, features=["language"], teacher_profile="paper")
        out.append(r["features"]["language"]["purity"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fit", action="store_true")
    ap.add_argument("--check", action="store_true")
    ap.add_argument("--lo", type=float, default=0.0)
    ap.add_argument("--hi", type=float, default=1.0)
    ap.add_argument("--steps", type=int, default=6)
    args = ap.parse_args()
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    print(f"# {platform.processor() or platform.machine()}, load {os.getloadavg()[0]:.2f}")
    if args.fit:
        lo, hi = args.lo, args.hi  # purity falls as the scale rises
        for _ in range(args.steps):
            mid = (lo + hi) / 2
            t0 = time.perf_counter()
            p = purity(mid, FIT_SEEDS)
            mean = sum(p) / len(p)
            print(
                json.dumps(
                    {
                        "scale": round(mid, 4),
                        "purity": p,
                        "mean": round(mean, 4),
                        "s": round(time.perf_counter() - t0, 1),
                    }
                ),
                flush=True,
            )
            lo, hi = (mid, hi) if mean > TARGET else (lo, mid)
    if args.check:
        from vlmvac.teacher.profile import PAPER_NAMING_SCALE

        for name, seeds in (("fit", FIT_SEEDS), ("held out", HELD_OUT)):
            p = purity(PAPER_NAMING_SCALE, seeds)
            print(
                json.dumps(
                    {
                        "scale": PAPER_NAMING_SCALE,
                        "seeds": name,
                        "purity": p,
                        "mean": round(sum(p) / len(p), 4),
                    }
                ),
                flush=True,
            )


if __name__ == "__main__":
    main()
