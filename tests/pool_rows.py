"""Rows for the pool's tests: valid rows of every table (`sample_rows`), and a storage of the
layout before robots (`old_storage`); shared by tests/pool/, tests/faults/ and bench/faults.py."""

from __future__ import annotations

import datetime as dt
import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from vlmvac.pool import Pool

RUN = "replay-s0"
NOW = dt.datetime(2026, 12, 1, 12, 0, tzinfo=dt.timezone.utc)


def keys(day: int, run: str = RUN, robot: str = "robot-0") -> dict:
    return {"robot_id": robot, "run_id": run, "method": "replay", "seed": 0, "day": day}


def sample_rows(table: str, n: int, day: int = 1, run: str = RUN) -> list[dict]:
    """n valid rows of `table` (values depend on the row index)."""
    out = []
    for i in range(n):
        base = {**keys(day, run), "frame_id": f"d{day}-f{i}", "image_sha": f"{i:064x}"}
        if table == "frames":
            row = {
                **base,
                "height": 96,
                "width": 128,
                "room": "gray carpet",
                "source": "sim",
                "gate_score": i / 10,
                "queried": i % 2 == 0,
                "deferred": False,
            }
        elif table == "experiences":
            row = {
                **base,
                "status": "ok",
                "raw_answer": "nail, avoid, 2, wooden floor",
                "item": "nail",
                "action": "avoid",
                "count": 2,
                "floor": "wooden floor",
                "boxes": np.arange(8, dtype=np.float32).reshape(2, 4),
                "classes": [0, 0],
                "embedding": np.full(384, i, np.float32),
                "model": "sim",
                "prompt_version": "v1",
                "latency_s": 0.5,
                "prompt_tokens": 100,
                "completion_tokens": 9,
                "cached": False,
            }
        elif table == "buffer":
            row = {**base, "cluster": i % 3, "source_day": day}
        elif table == "daily_metrics":
            row = {
                **keys(day, run),
                "room": "gray carpet",
                "f1": 0.5 + i,
                "precision": 0.6,
                "recall": 0.4,
                "frames": 270,
                "queries": 100,
                "deferred": 0,
                "parse_errors": 1,
                "train_samples": 300,
                "train_steps": 20,
                "train_sample_steps": 6000,
                "train_seconds": 30.0,
                "energy_j": 450.0,
                "energy_source": "estimate",
                "wall_seconds": 60.0,
                "stage_seconds": json.dumps({"train": 30.0}),
                "created_at": NOW,
            }
        elif table == "holdout_metrics":
            row = {**keys(day, run), "room": "gray carpet", "frames": 60, "f1": i / 4}
        elif table == "cluster_eval":
            row = {
                **keys(day, run),
                "feature": f"f{i}",
                "frames": 700,
                "clusters": 20,
                "purity": 0.9,
            }
        elif table == "runs":
            row = {**keys(0, run), "config_json": "{}", "created_at": NOW}
        else:
            raise KeyError(f"no sample rows for table {table!r}")
        out.append(row)
    return out


def old_storage(root: Path) -> Path:
    """Frames (2 days) and daily metrics in `pool/<t>/run_id=<r>/day=<d>/`, no robot_id column,
    and a checkpoint in `checkpoints/<run>/`."""
    pool = Pool(root)
    for day in (1, 2):
        pool.write_day("frames", RUN, day, sample_rows("frames", 3, day))
    pool.write_day("daily_metrics", RUN, 1, sample_rows("daily_metrics", 1, 1))
    for part in sorted(root.glob("pool/*/robot_id=robot-0/run_id=*/day=*/part-0.parquet")):
        table, run, day = part.parts[-5], part.parts[-3], part.parts[-2]
        old = root / "pool" / table / run / day / part.name
        old.parent.mkdir(parents=True)
        pq.write_table(pq.read_table(part).drop_columns(["robot_id"]), old)
    for robot in root.glob("pool/*/robot_id=robot-0"):
        shutil.rmtree(robot)
    (root / "checkpoints" / RUN).mkdir(parents=True)
    (root / "checkpoints" / RUN / "day-1.pt").write_bytes(b"weights")
    return root
