"""The `backfill` flow: virtual days 1..N of every method and seed, each run's days in order.

Each run is a chain of days (`flows.fanout`): in this process with one worker, side by side on
a Dask LocalCluster of worker threads otherwise.
"""

# No `from __future__ import annotations`: Prefect builds each flow's parameter model from
# these annotations, and a served run (loaded from the file entrypoint) cannot resolve them as
# strings (`NightlyModel is not fully defined`).

from dataclasses import replace

from prefect import flow, get_run_logger
from prefect.runtime import flow_run

from vlmvac.analysis.artifacts import artifact_key
from vlmvac.config import RunConfig
from vlmvac.student import ensure_base

from .artifacts import ProgressArtifact
from .fanout import run_chains
from .params import RunConfigModel, config_dict
from .progress import Progress


def _backfill_name() -> str:
    """backfill runs: backfill-METHODS-sSEEDS-Nd, e.g. backfill-replay-naive-s0-1-9d."""
    p = flow_run.parameters
    seeds = "-".join(str(s) for s in p["seeds"])
    return artifact_key("backfill", *p["methods"], f"s{seeds}", f"{p['days']}d")


@flow(name="backfill", flow_run_name=_backfill_name)
def backfill(
    config: RunConfigModel,
    days: int,
    methods: list[str],
    seeds: list[int],
    force: bool = False,
    workers: int = 1,
    run_suffix: str = "",
    progress: Progress | None = None,
) -> list[dict]:
    """Run virtual days 1..days in order for every method and seed; finished days are skipped.

    `run_suffix` is appended to each run's default id (a buffer-size sweep's `-b100`).
    `progress`: who hears of each day as it ends, and whether days draw their own bars (the
    CLI's, on a terminal); the flow's progress artifact listens to it too.

    With workers > 1 the runs go side by side on a Dask LocalCluster of that many worker
    threads, through prefect-dask; with automatic threads each day trains on its share of the
    cores, so a run whose neighbours have finished takes theirs (`vlmvac.student.cores`); see
    `flows.fanout`. workers=1 runs in this process.
    """
    config = config_dict(config)
    runs = [sweep_run(config, m, s, run_suffix) for s in seeds for m in methods]
    if runs:  # every run starts from the same pretrained base: build it once, before fanning out
        ensure_base(runs[0], log=get_run_logger().info)
    progress = progress or Progress()
    artifact = ProgressArtifact(flow_run.name or "backfill", len(runs) * days)
    with progress.listening(artifact):
        rows = run_chains(runs, days, force, progress, workers)
    if runs:
        artifact.finish(runs[0])
    return rows


def sweep_run(config: dict, method: str, seed: int, run_suffix: str = "") -> RunConfig:
    """The run of `method` and `seed` under `config`, its default id followed by `run_suffix`."""
    cfg = RunConfig.from_dict({**config, "method": method, "seed": seed, "run_id": ""})
    return replace(cfg, run_id=cfg.run_id + run_suffix) if run_suffix else cfg
