"""A small synthetic pool for the HTML report tests: metrics, holdout, buffers, answers, images."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vlmvac.pool import Pool
from vlmvac.types import AVOID, SUCK

# What a VLM might answer: markup and quotes that the page must show as text.
EVIL_ITEM = '<script>alert("x")</script><img src=x onerror=alert(1)> & "sock"'
DAYS = (1, 2, 3, 4)
ROOMS = ("gray carpet", "wooden floor", "zigzag carpet")


def f1_of(method: str, seed: int, day: int) -> float:
    """The F1 the fixture stores for a (method, seed, day)."""
    return (0.5 + 0.1 * seed + 0.01 * day) if method == "replay" else 0.2


def _metrics(method: str, seed: int, day: int) -> dict:
    f1 = f1_of(method, seed, day)
    return {
        "method": method,
        "seed": seed,
        "room": ROOMS[(day - 1) % 3],
        "f1": f1,
        "precision": f1,
        "recall": f1,
        "f1_paper": f1 - 0.1,
        "frames": 20,
        "queries": 10,
        "deferred": 0,
        "parse_errors": 0,
        "train_samples": 10,
        "train_steps": 2,
        "train_sample_steps": 20,
        "train_seconds": 1.5,
        "energy_j": 12.0,
        "energy_source": "estimate",
        "wall_seconds": 3.0,
    }


def frame_image(i: int) -> np.ndarray:
    """A 64x64 RGB frame: grey noise with one coloured square placed by i."""
    rng = np.random.default_rng(i)
    img = rng.integers(90, 140, (64, 64, 3), dtype=np.uint8)
    x = 8 + (i * 7) % 40
    img[20:36, x : x + 16] = ((i * 50) % 255, 200, 60)
    return img


def make_report_pool(root: Path) -> Path:
    """Two methods x two seeds x four days; replay-s0's buffer clustered, naive-s0's not."""
    pool = Pool(root)
    for method in ("replay", "naive"):
        for seed in (0, 1):
            run = f"{method}-s{seed}"
            pool.write_day(
                "runs",
                run,
                0,
                [{"method": method, "seed": seed, "config_json": json.dumps({"epochs": 2})}],
            )
            for day in DAYS:
                pool.write_day("daily_metrics", run, day, [_metrics(method, seed, day)])
                held = [
                    {"method": method, "seed": seed, "room": r, "frames": 5, "f1": 0.3 + 0.1 * j}
                    for j, r in enumerate(ROOMS[: min(day, 3)])
                ]
                pool.write_day("holdout_metrics", run, day, held)
    # replay-s0: cluster 0 holds 5 frames, cluster 1 two (one of them the VLM's odd answer)
    items = ["sock"] * 5 + ["crumbs", EVIL_ITEM]
    clusters = [0] * 5 + [1, 1]
    _buffer(pool, "replay-s0", "replay", items, clusters)
    _buffer(pool, "naive-s0", "naive", ["sock", "crumbs", "crumbs"], [None] * 3)
    return Path(root)


def _buffer(pool: Pool, run: str, method: str, items: list[str], clusters: list) -> None:
    day = DAYS[-1]
    buf, exps = [], []
    for i, (item, cluster) in enumerate(zip(items, clusters)):
        sha = pool.images.put(frame_image(i))
        fid = f"{run}-f{i}"
        suck = item == "crumbs"
        x = 8 + (i * 7) % 40
        boxes = [0.0, 0.0, 64.0, 64.0] if suck else [float(x), 20.0, float(x + 16), 36.0]
        buf.append(
            {
                "method": method,
                "seed": 0,
                "frame_id": fid,
                "image_sha": sha,
                "cluster": cluster,
                "source_day": day,
            }
        )
        exps.append(
            {
                "method": method,
                "seed": 0,
                "frame_id": fid,
                "image_sha": sha,
                "status": "ok",
                "item": item,
                "action": "suck" if suck else "avoid",
                "count": 1,
                "floor": "zigzag carpet",
                "boxes": boxes,
                "classes": [SUCK if suck else AVOID],
            }
        )
    pool.write_day("buffer", run, day, buf)
    pool.write_day("experiences", run, day, exps)
