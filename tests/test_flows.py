"""End to end through Prefect: three short days of two runs side by side, then a backfill that skips them."""

import pytest

from vlmvac.config import RunConfig
from vlmvac.pool import Pool

TINY = dict(
    frames_per_day=14,
    image_size=96,
    epochs=1,
    max_train_seconds=3.0,
    threads=1,
    pretrain_frames=24,
    pretrain_epochs=1,
)


@pytest.mark.usefixtures("prefect_harness")
def test_backfill_three_days_through_prefect(tmp_path):
    from prefect.client.orchestration import get_client

    from flows.day import backfill

    cfg = RunConfig(storage=tmp_path, **TINY).to_dict()  # default embedder: the real MiniLM model
    rows = backfill(cfg, days=3, methods=["replay", "naive"], seeds=[0], workers=2)
    assert [(r["run_id"], r["day"]) for r in rows] == [
        (run, d) for run in ("replay-s0", "naive-s0") for d in (1, 2, 3)
    ]
    assert [r["room"] for r in rows[:3]] == ["gray carpet", "wooden floor", "zigzag carpet"]
    pool = Pool(tmp_path)
    metrics = pool.read("daily_metrics").to_pylist()
    assert sorted((m["run_id"], m["day"]) for m in metrics) == sorted(
        (r["run_id"], r["day"]) for r in rows
    )
    emb = pool.read("experiences", "status = 'ok'").column("embedding").to_pylist()
    assert emb and all(len(e) == 384 for e in emb)

    with get_client(sync_client=True) as client:
        names = {t.name.rsplit("-", 1)[0] for t in client.read_task_runs()}
    for step in (
        "ingest",
        "gate",
        "query-teacher",
        "append-to-pool",
        "evaluate",
        "build-buffer",
        "fine-tune",
        "record-metrics",
    ):
        assert step in names, step

    # a second backfill finds every day done: nothing reruns, nothing duplicates
    assert backfill(cfg, days=3, methods=["replay", "naive"], seeds=[0], workers=2) == []
    assert pool.read("daily_metrics").num_rows == 6
    assert pool.read("frames").num_rows == 6 * 14
