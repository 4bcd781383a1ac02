"""The `fleet` flow: N robots, each in its own home, running D operating days per method on Dask.

Robots are `robot-0`..`robot-{N-1}` (robot-0 lives in the paper's home, the others in homes
drawn from their ids: `vlmvac.sources.world.home_for`). Each (robot, method) pair is one run, named
ROBOT-METHOD-sSEED past robot-0, with its own checkpoints, so each robot's night loads its own
student. The runs' days fan out through prefect-dask (`flows.fanout`): a LocalCluster of
`workers` processes, or the scheduler at `dask_address`.
"""

# No `from __future__ import annotations`: Prefect builds each flow's parameter model from
# these annotations, and a served run (loaded from the file entrypoint) cannot resolve them as
# strings (`NightlyModel is not fully defined`).

from prefect import flow, get_run_logger
from prefect.runtime import flow_run

from vlmvac.pipeline.runs import fleet_runs
from vlmvac.student import ensure_base

from .artifacts import ProgressArtifact
from .day import AS_FLOW, IN_TASK
from .fanout import run_chains
from .params import RunConfigModel, config_dict
from .progress import Progress

FLEET_METHODS = ("replay",)


def _fleet_name() -> str:
    """fleet runs: fleet-Nr-Dd, e.g. fleet-4r-2d."""
    p = flow_run.parameters
    return f"fleet-{p['robots']}r-{p['days']}d"


@flow(name="fleet", flow_run_name=_fleet_name)
def fleet(
    config: RunConfigModel,
    robots: int,
    days: int,
    methods: list[str] | None = None,
    force: bool = False,
    workers: int = 2,
    dask_address: str | None = None,
    day_flows: bool = False,
    progress: Progress | None = None,
) -> list[dict]:
    """Days 1..days of every robot x method, each run's days once and in order, on Dask.

    Finished days are skipped (a killed fleet resumes where it stopped); a progress artifact
    counts robots x methods x days and the last artifact is the whole Table I. methods: replay
    when not given. day_flows: each day an `operating-day` flow with a task per step (as
    backfill's); by default each day runs inside its `chain-day` task through the library, with
    the same artifacts and log line, as a fleet's API traffic is what grows with its robots.
    progress: who hears of each day as it ends (the CLI's bars, on a terminal); the flow's
    progress artifact listens to it too.
    """
    if robots < 1 or days < 1:
        raise ValueError(f"a fleet needs at least one robot and one day, got {robots}, {days}")
    config = config_dict(config)
    runs = fleet_runs(config, robots, methods or list(FLEET_METHODS))
    ensure_base(runs[0], log=get_run_logger().info)  # the shared base, once, before fanning out
    progress = progress or Progress()
    artifact = ProgressArtifact(flow_run.name or "fleet", len(runs) * days)
    with progress.listening(artifact):
        run_day = AS_FLOW if day_flows else IN_TASK
        rows = run_chains(runs, days, force, progress, workers, dask_address, run_day)
    artifact.finish(runs[0])
    return rows
