"""The run registry: which runs exist under a storage root, their configs, and their progress."""

from __future__ import annotations

import json
import zipfile

from vlmvac.config import RunConfig
from vlmvac.errors import NotFound
from vlmvac.pool import Pool
from vlmvac.pool.rows import run_keys, run_row
from vlmvac.storage import RemotePath, StoragePath
from vlmvac.student import checkpoint_path


class RunConfigChanged(ValueError):
    """A run with finished days asked to go on under settings that change its results."""


def record_run(cfg: RunConfig, pool: Pool | None = None, traits: dict | None = None) -> None:
    """Write the run's configuration to `runs` (replacing the stored one), so `serve` and
    `report` find it, with `traits`: what its backends say of themselves that a report reads
    without importing them (`backends.report_traits`). Unchecked: a day does so once its own
    rows are about to be written, after `check_unchanged` passed at its start."""
    pool = pool or Pool(cfg.storage, cfg.robot_id)
    keys = run_keys(cfg.run_id, cfg.method, cfg.seed, 0, cfg.robot_id)
    pool.write_day("runs", cfg.run_id, 0, [run_row(keys, {**cfg.to_dict(), **(traits or {})})])


def check_unchanged(cfg: RunConfig, pool: Pool | None = None, day: int | None = None) -> None:
    """RunConfigChanged naming the fields when the run has finished days (other than `day`, the
    one about to be redone) that ran under other settings."""
    pool = pool or Pool(cfg.storage, cfg.robot_id)
    found = pool.read("runs", run_id=cfg.run_id).to_pylist()
    if not found:
        return
    stored = json.loads(found[-1]["config_json"])
    changed = cfg.result_changes(stored)
    if not changed:
        return
    days = set(pool.read("daily_metrics", run_id=cfg.run_id).column("day").to_pylist())
    if not days - {day}:
        return
    mine = cfg.to_dict()
    what = ", ".join(f"{c} {stored[c]!r} -> {mine[c]!r}" for c in changed)
    raise RunConfigChanged(
        f"run {cfg.run_id} has finished days under other settings ({what}); name a new run with "
        "--run-id, or backfill with --force to redo every day with the new settings"
    )


def run_config(storage: StoragePath | str, run_id: str) -> RunConfig:
    """The configuration a run was registered with (its storage root is the one given)."""
    rows = Pool(storage).read("runs", run_id=run_id).to_pylist()
    if not rows:
        raise NotFound(f"no run {run_id!r} under {storage}")
    return RunConfig.from_dict({**json.loads(rows[-1]["config_json"]), "storage": storage})


def day_done(cfg: RunConfig, day: int, pool: Pool | None = None) -> bool:
    """Whether the day finished: its metrics row says no teacher request failed and some frame
    was read if any was given, and its student checkpoint is whole (a truncated one is not done)."""
    if not checkpoint_whole(checkpoint_path(cfg, day)):
        return False
    found = (
        (pool or Pool(cfg.storage, cfg.robot_id))
        .read("daily_metrics", run_id=cfg.run_id, day=day)
        .to_pylist()
    )
    return bool(found) and not any(
        r.get("failed") or (r.get("skipped") and not r.get("frames")) for r in found
    )


def checkpoint_whole(path: StoragePath) -> bool:
    """Whether `path` is a complete torch checkpoint: a zip whose directory (at its end) reads."""
    try:
        if isinstance(path, RemotePath):
            with path.fs.open(path.path, "rb") as f, zipfile.ZipFile(f) as z:
                return bool(z.namelist())
        with zipfile.ZipFile(path) as z:
            return bool(z.namelist())
    except (OSError, zipfile.BadZipFile):
        return False


def next_day(cfg: RunConfig) -> int:
    """The first day of the run that has not finished (days run in order)."""
    pool = Pool(cfg.storage, cfg.robot_id)
    day = 1
    while day_done(cfg, day, pool):
        day += 1
    return day


def robot_ids(robots: int) -> list[str]:
    """A fleet's robots: robot-0 .. robot-{robots-1}."""
    return [f"robot-{r}" for r in range(robots)]


def fleet_runs(config: dict, robots: int, methods: list[str]) -> list[RunConfig]:
    """One run per (robot, method) of a fleet, robot by robot, each under its default run id
    (METHOD-sSEED for robot-0, ROBOT-METHOD-sSEED past it)."""
    return [
        RunConfig.from_dict({**config, "robot_id": robot, "method": m, "run_id": ""})
        for robot in robot_ids(robots)
        for m in methods
    ]
