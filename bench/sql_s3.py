"""`vlmvac sql` on a fleet-sized pool, on local disk and on S3 (moto's server on loopback).

Run: `python bench/sql_s3.py [--before DIR] [--rows 8000000] [--partitions 80] [--repeat 5]`.
It builds a pool of `rows` frames in `partitions` run partitions of equal size, plus a demo's
other tables (3 methods x 9 days of experiences, buffers, daily and holdout metrics, runs) and
images, uploads it to moto's S3 server, and times `SELECT 1` and
`SELECT run_id, count(*), avg(gate_score) FROM frames GROUP BY 1` through the CLI, locally and
on S3 (medians of `repeat`), plus `vlmvac --help` (startup). With `--before DIR` (a checkout of
an earlier revision, e.g. `git worktree add /tmp/before main`) the same runs go through that
checkout's CLI first. Then the pool grows to twice the frames and the current CLI runs again.
One JSON line per (revision, size): startup_s, local_select1_s, local_groupby_s, s3_select1_s,
s3_groupby_s, objects, rows.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from s3 import BUCKET, environment, make_bucket, moto_server  # noqa: E402

from vlmvac.pool import TABLES, ImageStore, Pool  # noqa: E402

SELECT1 = "SELECT 1"
GROUPBY = "SELECT run_id, count(*), avg(gate_score) FROM frames GROUP BY 1"
DEMO_RUNS = ("replay-s0", "naive-s0", "cumulative-s0")
DEMO_DAYS = 9
FRAMES_A_DAY = 90


def frames_partition(run: str, day: int, n: int, rng: np.random.Generator) -> pa.Table:
    """`n` frame rows of one (run, day), built column by column."""
    score = rng.random(n)
    cols = {
        "robot_id": pa.array(["robot-0"] * n),
        "run_id": pa.array([run] * n),
        "method": pa.array([run.split("-")[0]] * n),
        "seed": pa.array(np.zeros(n, np.int64)),
        "day": pa.array(np.full(n, day, np.int64)),
        "frame_id": pa.array([f"{run}-d{day}-{i}" for i in range(n)]),
        "image_sha": pa.array([f"{i:064x}" for i in range(n)]),
        "height": pa.array(np.full(n, 480, np.int64)),
        "width": pa.array(np.full(n, 640, np.int64)),
        "room": pa.array(["wooden floor"] * n),
        "source": pa.array(["world"] * n),
        "gate_score": pa.array(score),
        "conf_score": pa.array(score),
        "ood_factor": pa.array(np.ones(n)),
        "pred_boxes": pa.array([[1.0, 2.0, 30.0, 40.0]] * n, pa.list_(pa.float32())),
        "pred_scores": pa.array([[0.5]] * n, pa.list_(pa.float32())),
        "pred_classes": pa.array([[0]] * n, pa.list_(pa.int64())),
        "queried": pa.array(score < 0.3),
        "deferred": pa.array(np.zeros(n, bool)),
        "error": pa.nulls(n, pa.string()),
    }
    return pa.table(cols, schema=TABLES["frames"])


def demo_tables(pool: Pool, rng: np.random.Generator) -> None:
    """What a 9-day, 3-method demo stores besides its frames, and its images."""
    images = ImageStore(pool.root)
    for seed, run in enumerate(DEMO_RUNS):
        method = run.split("-")[0]
        key = {"robot_id": "robot-0", "run_id": run, "method": method, "seed": 0}
        pool.write_day("runs", run, 0, [{**key, "day": 0, "config_json": "{}"}])
        for day in range(1, DEMO_DAYS + 1):
            shas = [
                images.put(rng.integers(0, 255, (32, 32, 3), dtype=np.uint8))
                for _ in range(FRAMES_A_DAY)
            ]
            base = {**key, "day": day}
            emb = rng.standard_normal((30, 512)).astype(np.float32)
            pool.write_day(
                "experiences",
                run,
                day,
                [
                    {
                        **base,
                        "frame_id": f"f{i}",
                        "image_sha": shas[i],
                        "status": "ok",
                        "item": "nail",
                        "action": "avoid",
                        "embedding": emb[i],
                    }
                    for i in range(30)
                ],
            )
            pool.write_day(
                "buffer",
                run,
                day,
                [
                    {**base, "frame_id": f"f{i}", "image_sha": shas[i], "source_day": day}
                    for i in range(20)
                ],
            )
            metrics = {"frames": FRAMES_A_DAY, "queries": 30, "deferred": 0, "parse_errors": 0}
            train = {"train_samples": 20, "train_steps": 6, "train_sample_steps": 120}
            pool.write_day(
                "daily_metrics",
                run,
                day,
                [
                    {
                        **base,
                        **metrics,
                        **train,
                        "f1": 0.5 + seed / 10,
                        "train_seconds": 1.0,
                        "energy_j": 3.0,
                        "energy_source": "estimate",
                        "wall_seconds": 4.0,
                    }
                ],
            )
            pool.write_day(
                "holdout_metrics", run, day, [{**base, "room": "gray carpet", "frames": 40}]
            )


def build(root: Path, rows: int, partitions: int, start: int = 0) -> None:
    """Frames partitions `start`..`partitions`-1 of rows/partitions each (and, first, the rest)."""
    pool = Pool(root)
    rng = np.random.default_rng(start)
    if start == 0:
        demo_tables(pool, rng)
    per = rows // partitions
    for k in range(start, partitions):
        run = f"fleet-s{k}"
        pool.write_day("frames", run, 1, frames_partition(run, 1, per, rng))


def upload(root: Path, endpoint: str, prefix: str) -> int:
    """Copy every file under `root` to s3://BUCKET/prefix (threads); the object count."""
    import boto3

    s3 = boto3.client(
        "s3", endpoint_url=endpoint, aws_access_key_id="testing", aws_secret_access_key="testing"
    )
    files = [p for p in root.rglob("*") if p.is_file()]

    def put(p: Path) -> None:
        s3.upload_file(str(p), BUCKET, f"{prefix}/{p.relative_to(root)}")

    with cf.ThreadPoolExecutor(8) as ex:
        list(ex.map(put, files))
    return len(files)


def timed_cli(tree: Path, argv: list[str], env: dict[str, str], repeat: int) -> float:
    """Median seconds of `python -m flows.cli ARGV` run from the checkout `tree`."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = subprocess.run(
            [sys.executable, "-m", "flows.cli", *argv],
            cwd=tree,
            env={**env, "PYTHONPATH": str(tree)},
            capture_output=True,
            text=True,
        )
        times.append(time.perf_counter() - t0)
        if out.returncode != 0:
            raise RuntimeError(f"{argv} in {tree} failed: {out.stderr[-2000:]}")
    return round(statistics.median(times), 3)


def measure(
    tree: Path, local: Path, url: str, env: dict[str, str], repeat: int, objects: int, rows: int
) -> dict:
    """The JSON line of one checkout on one pool."""
    sql = ["sql", "--format", "csv", "--storage"]
    return {
        "revision": "before" if tree != REPO else "after",
        "startup_s": timed_cli(tree, ["--help"], env, repeat),
        "local_select1_s": timed_cli(tree, [*sql, str(local), SELECT1], env, repeat),
        "local_groupby_s": timed_cli(tree, [*sql, str(local), GROUPBY], env, repeat),
        "s3_select1_s": timed_cli(tree, [*sql, url, SELECT1], env, repeat),
        "s3_groupby_s": timed_cli(tree, [*sql, url, GROUPBY], env, repeat),
        "objects": objects,
        "rows": rows,
    }


def main(argv: list[str] | None = None) -> list[dict]:
    """Build, upload, time; print one JSON line per (revision, size)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, default=None, help="a checkout of the old revision")
    ap.add_argument("--rows", type=int, default=8_000_000)
    ap.add_argument("--partitions", type=int, default=80)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    lines = []
    with tempfile.TemporaryDirectory() as tmp, moto_server(process=False) as endpoint:
        make_bucket(endpoint)
        env = {**os.environ, **environment(endpoint)}
        os.environ.update(environment(endpoint))
        local = Path(tmp) / "pool"
        t0 = time.perf_counter()
        build(local, args.rows, args.partitions)
        objects = upload(local, endpoint, "small")
        print(f"built and uploaded {objects} objects in {time.perf_counter() - t0:.0f} s")
        url = f"s3://{BUCKET}/small"
        trees = ([args.before] if args.before else []) + [REPO]
        for tree in trees:
            lines.append(measure(tree, local, url, env, args.repeat, objects, args.rows))
            print(json.dumps(lines[-1]), flush=True)
        build(local, 2 * args.rows, 2 * args.partitions, start=args.partitions)
        objects = upload(local, endpoint, "large")
        url = f"s3://{BUCKET}/large"
        lines.append(measure(REPO, local, url, env, args.repeat, objects, 2 * args.rows))
        print(json.dumps(lines[-1]), flush=True)
    return lines


if __name__ == "__main__":
    main()
