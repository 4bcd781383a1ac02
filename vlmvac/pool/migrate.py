"""`vlmvac migrate`: convert a local storage of the layout before robots to robot-0's, once."""

from __future__ import annotations

import contextlib
import fcntl
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from vlmvac.config import DEFAULT_ROBOT
from vlmvac.storage import space_checked

from .layout import PART
from .store import _with_keys, partition_file, write_partition

LOCK_NAME = ".migrate.lock"
LOCK_WAIT_S = 60.0  # a second `migrate` waits this long for the first, then says so


class MigrationBusy(RuntimeError):
    """Another `vlmvac migrate` is converting the same storage."""


@dataclass
class Migrated:
    """What a migration did: partitions moved, and the old ones it left (with why)."""

    moved: int = 0
    # (old partition, its current-layout partition that already exists and was kept)
    kept: list[tuple[Path, Path]] = field(default_factory=list)
    damaged: list[Path] = field(default_factory=list)


@contextlib.contextmanager
def migration_lock(root: Path, wait_s: float | None = None) -> Iterator[None]:
    """Hold `root/.migrate.lock` (an flock: released when the process ends, however it ends);
    MigrationBusy after `wait_s` (default LOCK_WAIT_S) if another process holds it."""
    wait = LOCK_WAIT_S if wait_s is None else wait_s
    path = root / LOCK_NAME
    with open(path, "a") as f:
        deadline = time.monotonic() + wait
        while True:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    raise MigrationBusy(
                        f"another `vlmvac migrate` is converting {root} (it holds {path}); "
                        f"waited {wait:g}s: run it again once that one has ended"
                    ) from None
                time.sleep(0.1)
        yield


def migrate_layout(root: str | os.PathLike, wait_s: float | None = None) -> Migrated:
    """Move a local storage of the layout before robots to robot-0's.

    `pool/<t>/run_id=<r>/day=<d>/part-0.parquet` is rewritten (with its robot_id column) to
    `pool/<t>/robot_id=robot-0/run_id=<r>/...` and then removed; `checkpoints/<run>/day-N.pt`
    moves to `checkpoints/robot-0/<run>/`. Each step is atomic and a rerun finishes an
    interrupted one; on a storage of the current layout it does nothing. A partition of the
    current layout is never overwritten: an old one whose current partition already exists
    with other rows is left in place and listed in `kept` (and a damaged one in `damaged`).
    One migration at a time per storage (`migration_lock`, a local file lock: object storage
    never had the old layout).
    """
    root = Path(root)
    done = Migrated()
    with migration_lock(root, wait_s):
        for old in sorted(root.glob(f"pool/*/run_id=*/day=*/{PART}")):
            table = old.parent.parent.parent.name
            run = old.parent.parent.name.removeprefix("run_id=")
            try:
                day = int(old.parent.name.removeprefix("day="))
                data = pq.read_table(old)
            except (OSError, ValueError, pa.ArrowException):
                done.damaged.append(old)  # left where it is, for the user to see
                continue
            path = partition_file(root, table, DEFAULT_ROBOT, run, day)
            converted = _with_keys(table, DEFAULT_ROBOT, run, day, data)
            if path.exists():
                if not _holds(path, converted):
                    done.kept.append((old, path))
                    continue
            else:
                with space_checked(path):
                    write_partition(path, converted)
            # written, or written by a migration interrupted before this unlink
            old.unlink()
            for d in (old.parent, old.parent.parent):
                try:
                    d.rmdir()
                except OSError:
                    break
            done.moved += 1
        robot_dir = root / "checkpoints" / DEFAULT_ROBOT
        for run_dir in sorted({p.parent for p in root.glob("checkpoints/*/day-*.pt")}):
            if run_dir.name != DEFAULT_ROBOT:
                robot_dir.mkdir(parents=True, exist_ok=True)
                if not (robot_dir / run_dir.name).exists():
                    os.replace(run_dir, robot_dir / run_dir.name)
    return done


def _holds(path: Path, data: pa.Table) -> bool:
    """Whether the partition file at `path` holds exactly `data` (an unreadable one does not)."""
    try:
        return pq.read_table(path).equals(data)
    except (OSError, ValueError, pa.ArrowException):
        return False
