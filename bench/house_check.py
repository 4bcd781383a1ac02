"""The house check: a refactor must leave what a run computes as it was.

python bench/house_check.py --storage /tmp/house            # digests of this tree's runs
python bench/house_check.py --storage /tmp/house --expect /tmp/house-before.json

A 3-day, 4-method backfill (seed 0, tiny settings, one thread, one worker so that every run is
bit-for-bit repeatable) under the oracle and the default teacher, through the CLI. Prints one
JSON object: per profile, the sha256 of each table's rows as CSV (the columns that measure the
clock left out) and of each checkpoint's bytes. With `--expect`, exits 1 naming what differs.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

PROFILES = ("oracle", "default")
METHODS = "replay,naive,cumulative,random"
TINY = ["--days", "3", "--seeds", "0", "--frames-per-day", "40", "--image-size", "64"]
TINY += ["--epochs", "2", "--pretrain-frames", "200", "--pretrain-epochs", "2", "--workers", "1"]
TINY += ["--threads", "1", "--no-plots", "--buffer-size", "60", "--n-clusters", "5"]
CLOCK = {"train_seconds", "energy_j", "wall_seconds", "stage_seconds", "created_at", "run_id"}
CLOCK |= {"energy_source", "seconds", "config_json"}
TABLES = ("daily_metrics", "experiences", "frames", "buffer", "holdout_metrics")


def cli(*argv: str) -> str:
    """`vlmvac ARGV` in a subprocess; its stdout."""
    cmd = [sys.executable, "-m", "vlmvac_flows.cli", *argv]
    return subprocess.run(cmd, check=True, capture_output=True, text=True).stdout


def table_digest(storage: Path, table: str) -> str:
    """sha256 of a table's rows, sorted, without the columns that measure the clock."""
    cols = cli("sql", f"DESCRIBE {table}", "--storage", str(storage), "--format", "csv")
    names = [line.split(",")[0] for line in cols.splitlines()[1:] if line]
    keep = ", ".join(f'"{n}"' for n in names if n not in CLOCK)
    sql = f"SELECT {keep} FROM {table} ORDER BY ALL"
    rows = cli("sql", sql, "--storage", str(storage), "--format", "csv", "--limit", "0")
    return hashlib.sha256(rows.encode()).hexdigest()


def checkpoint_digest(path: Path) -> str:
    """sha256 of a checkpoint's contents: its tensors' bytes and its other values (a file's own
    bytes also hold the zip writer's record order and padding)."""
    import torch

    h = hashlib.sha256()

    def feed(key: str, value) -> None:
        h.update(key.encode())
        if isinstance(value, torch.Tensor):
            h.update(value.detach().cpu().contiguous().numpy().tobytes())
        elif isinstance(value, dict):
            for k in sorted(value):
                feed(f"{key}.{k}", value[k])
        else:
            h.update(repr(value).encode())

    feed("", torch.load(path, map_location="cpu", weights_only=False))
    return h.hexdigest()


def digests(root: Path) -> dict:
    """Run each profile's backfill in ROOT/PROFILE; the digests of what it wrote."""
    out: dict = {}
    for profile in PROFILES:
        storage = root / profile
        shutil.rmtree(storage, ignore_errors=True)
        cli("backfill", *TINY, "--methods", METHODS, "--teacher-profile", profile,
            "--storage", str(storage), "--base-dir", str(root / "base"))  # fmt: skip
        got = {t: table_digest(storage, t) for t in TABLES}
        for pt in sorted((storage / "checkpoints").rglob("*.pt")):
            got[str(pt.relative_to(storage))] = checkpoint_digest(pt)
        out[profile] = got
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--storage", type=Path, required=True, help="a scratch folder")
    ap.add_argument("--expect", type=Path, help="a JSON of digests to compare with")
    a = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    got = digests(a.storage)
    print(json.dumps(got, indent=1, sort_keys=True))
    if a.expect is None:
        return 0
    want = json.loads(a.expect.read_text())
    bad = [
        f"{p}: {k}"
        for p in PROFILES
        for k in sorted(set(want.get(p, {})) | set(got[p]))
        if want.get(p, {}).get(k) != got[p].get(k)
    ]
    for line in bad:
        print("differs:", line, file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
