"""Fleet throughput on Dask: the same robots x days job on 1 and on 2 Dask workers; prints one
JSON line with both wall times and the ratio (the issue's target: >= 1.6 on 2 cores).

python bench/fleet.py                                  # 8 robots x 2 days of 120 frames (~3 min)
python bench/fleet.py --frames-per-day 270 --epochs 6 --base pretrained --embedder minilm
python bench/fleet.py --robots 4 --days 1 --frames-per-day 20 --epochs 1    # a quick look

Both sides run the `fleet` flow through prefect-dask against a LocalCluster this script starts
(n workers, one thread each, with the quiet config of the clusters `--workers K` starts) and
hands to the flow as --dask-address would, so both do the same
work with the same one torch thread per day; cluster start-up is not timed. A one-robot,
one-day fleet first warms Prefect's temporary server and the workers' imports. Each timed fleet
writes a fresh storage folder. The load average (the machine may be shared) is printed too.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import vlmvac_flows  # noqa: F401  (Prefect's offline environment)


def main() -> None:
    """Time the fleet on 1 and 2 workers and print one JSON line."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", type=int, default=8)
    p.add_argument("--days", type=int, default=2)
    p.add_argument("--frames-per-day", type=int, default=120)
    p.add_argument("--epochs", type=int, default=4)
    p.add_argument("--image-size", type=int, default=96)
    p.add_argument("--embedder", default="tfidf")
    p.add_argument("--base", default="scratch", choices=("scratch", "pretrained"))
    p.add_argument("--workers", type=int, nargs=2, default=[1, 2], metavar=("A", "B"))
    p.add_argument("--reps", type=int, default=1)
    a = p.parse_args()

    import dask
    from distributed import LocalCluster
    from vlmvac_flows.fanout import QUIET_DASK, WORKER_ENV
    from vlmvac_flows.fleet import fleet

    from vlmvac.config import RunConfig

    root = Path(tempfile.mkdtemp(prefix="vlmvac-fleet-bench-"))
    base = dict(
        frames_per_day=a.frames_per_day,
        epochs=a.epochs,
        image_size=a.image_size,
        embedder=a.embedder,
        base=a.base,
        base_dir=str(root / "base"),
        energy_idle_s=0.0,
    )

    def run(name: str, workers: int, robots: int, days: int) -> float:
        cfg = RunConfig(storage=root / name, **base)
        with (
            dask.config.set(QUIET_DASK),
            LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                dashboard_address=None,
                silence_logs=40,
                env=dict(WORKER_ENV),
            ) as cluster,
        ):
            t0 = time.perf_counter()
            rows = fleet(cfg.to_dict(), robots, days, dask_address=cluster.scheduler_address)
            seconds = time.perf_counter() - t0
        assert len(rows) == robots * days, f"{name}: {len(rows)} of {robots * days} days ran"
        return seconds

    load_before = os.getloadavg()
    run("warm", 1, 1, 1)
    times: dict[int, list[float]] = {w: [] for w in a.workers}
    for rep in range(a.reps):
        for w in a.workers if rep % 2 == 0 else a.workers[::-1]:
            times[w].append(run(f"w{w}-{rep}", w, a.robots, a.days))
    (w1, w2), load_after = a.workers, os.getloadavg()
    best = {w: min(t) for w, t in times.items()}
    print(
        json.dumps(
            {
                "robots": a.robots,
                "days": a.days,
                "frames_per_day": a.frames_per_day,
                "epochs": a.epochs,
                f"workers_{w1}_s": round(best[w1], 1),
                f"workers_{w2}_s": round(best[w2], 1),
                "throughput_ratio": round(best[w1] / best[w2], 3),
                "cpus": os.cpu_count(),
                "loadavg_before": [round(x, 2) for x in load_before],
                "loadavg_after": [round(x, 2) for x in load_after],
            }
        )
    )


if __name__ == "__main__":
    main()
