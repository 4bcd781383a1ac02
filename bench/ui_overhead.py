"""What the Prefect artifacts and progress display cost a demo: one backfill with them and one
without, in one process, alternated; prints the wall-time ratio (the issue's bar: <= 1.03).

python bench/ui_overhead.py                       # 3 demo-sized days of replay, twice each way
python bench/ui_overhead.py --days 2 --frames-per-day 40 --epochs 1 --reps 1   # a quick look

Each backfill runs in a fresh storage folder (the pretrained base is shared and built first), so
both ways do the same work; "without" replaces the artifact calls with no-ops.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import tempfile
import time
from pathlib import Path
from unittest import mock

import vlmvac_flows  # noqa: F401  (Prefect's offline environment)


def main() -> None:
    """Time the backfills and print one JSON line with the ratio."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--days", type=int, default=3)
    p.add_argument("--frames-per-day", type=int, default=270)
    p.add_argument("--epochs", type=int, default=6)  # the demo's nightly budget
    p.add_argument("--reps", type=int, default=2)
    a = p.parse_args()

    from vlmvac_flows import backfill as flow_backfill
    from vlmvac_flows import day as flow_day

    from vlmvac.config import RunConfig

    root = Path(tempfile.mkdtemp(prefix="vlmvac-ui-bench-"))
    base = dict(frames_per_day=a.frames_per_day, epochs=a.epochs, base_dir=str(root / "base"))

    class NoProgress:
        def __init__(self, *args, **kw):
            pass

        def __call__(self, *args):
            pass

        def finish(self, *args):
            pass

    def run(n: int, with_ui: bool) -> float:
        cfg = RunConfig(storage=root / f"{'ui' if with_ui else 'plain'}-{n}", **base)
        t0 = time.perf_counter()
        with contextlib.ExitStack() as stack:
            if not with_ui:
                stack.enter_context(
                    mock.patch.object(flow_day, "publish_day", lambda *a, **kw: None)
                )
                stack.enter_context(
                    mock.patch.object(flow_backfill, "ProgressArtifact", NoProgress)
                )
            flow_backfill.backfill(cfg.to_dict(), a.days, ["replay"], [0])
        return time.perf_counter() - t0

    run(-1, False)  # builds the shared base and warms Prefect's temporary server
    times: dict[str, list[float]] = {"with": [], "without": []}
    for n in range(a.reps):
        for with_ui in (n % 2 == 0, n % 2 != 0):  # alternate which goes first
            times["with" if with_ui else "without"].append(run(n, with_ui))
    ratio = min(times["with"]) / min(times["without"])
    print(json.dumps({"seconds": times, "ratio_with_to_without": round(ratio, 4), **vars(a)}))


if __name__ == "__main__":
    main()
