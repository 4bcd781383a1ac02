"""End to end through Prefect: three short days of two runs side by side, then a backfill that skips them."""

import json
from datetime import datetime, timezone

import pytest
from conftest import server_artifacts
from prefect.client.orchestration import get_client
from prefect.client.schemas.filters import TaskRunFilter, TaskRunFilterStartTime
from tiny import CLI_TINY, tiny_config

from vlmvac.pool import Pool


@pytest.mark.slow
@pytest.mark.usefixtures("prefect_harness")
def test_backfill_three_days_through_prefect(tmp_path):
    from flows.backfill import backfill
    from flows.progress import Progress

    # the real MiniLM model; epochs alone bound training, so the runs below can match exactly
    cfg = tiny_config(tmp_path, embedder="minilm", max_train_seconds=None).to_dict()
    quiet = Progress(plots=False)  # the day artifacts' plots: tests/flows/test_prefect_ui.py
    # the session's server holds other tests' runs too: look only at what this backfill made
    earlier, since = {a.id for a in server_artifacts(kind="progress")}, datetime.now(timezone.utc)
    rows = backfill(cfg, days=3, methods=["replay", "naive"], seeds=[0], workers=2, progress=quiet)
    assert [(r["run_id"], r["day"]) for r in rows] == [
        (run, d) for run in ("replay-s0", "naive-s0") for d in (1, 2, 3)
    ]
    assert [r["room"] for r in rows[:3]] == ["gray carpet", "wooden floor", "zigzag carpet"]
    pool = Pool(tmp_path)
    metrics = pool.read("daily_metrics").to_pylist()
    assert sorted((m["run_id"], m["day"]) for m in metrics) == sorted(
        (r["run_id"], r["day"]) for r in rows
    )
    emb = [e["embedding"] for e in pool.read("experiences").to_pylist() if e["status"] == "ok"]
    assert emb and all(len(e) == 384 for e in emb)

    ours = TaskRunFilter(start_time=TaskRunFilterStartTime(after_=since))
    with get_client(sync_client=True) as client:
        task_runs = {t.name for t in client.read_task_runs(task_run_filter=ours)}
        names = {t.rsplit("-", 1)[0] for t in task_runs}
    progress = [a for a in server_artifacts(kind="progress") if a.id not in earlier]
    # each run's days are one chain task, and each day reached the progress as it ended
    assert (
        len(progress) == 1
        and progress[0].data == 100.0
        and "6 of 6 run-days" in progress[0].description
    )
    assert {"replay-s0", "naive-s0"} <= task_runs
    steps = ["ingest", "gate", "query-teacher", "append-to-pool", "evaluate", "build-buffer"]
    steps += ["fine-tune", "evaluate-holdout"]
    for step in [*steps, "record-metrics"]:
        assert step in names, step
    # the flow's tasks ran the plain day's steps, in the same order
    timed = [list(json.loads(r["stage_seconds"])) for r in rows]
    assert all(t == [s.replace("-", "_") for s in steps] for t in timed)

    # a second backfill finds every day done: nothing reruns, nothing duplicates
    assert (
        backfill(cfg, days=3, methods=["replay", "naive"], seeds=[0], workers=2, progress=quiet)
        == []
    )
    assert pool.read("daily_metrics").num_rows == 6
    assert pool.read("frames").num_rows == 6 * 14

    # side by side, the runs learn exactly what they learn one after the other
    import torch

    alone = {**cfg, "storage": str(tmp_path / "alone")}
    backfill(alone, days=3, methods=["replay", "naive"], seeds=[0], workers=1, progress=quiet)
    for run in ("replay-s0", "naive-s0"):
        for d in (1, 2, 3):
            a, b = (
                torch.load(root / "checkpoints" / "robot-0" / run / f"day-{d}.pt")["state_dict"]
                for root in (tmp_path, tmp_path / "alone")
            )
            assert all(torch.equal(a[k], b[k]) for k in a), (run, d)


@pytest.mark.slow
@pytest.mark.usefixtures("prefect_harness")
def test_reproduce_prints_table_one_as_json(tmp_path, capsys):
    import json

    from flows.cli import main

    tiny = ["--frames-per-day", "10", "--image-size", "64", "--epochs", "1", "--threads", "1"]
    tiny += ["--embedder", "tfidf", "--holdout-frames", "0", "--energy-idle-s", "0"]
    tiny += ["--pretrain-frames", "16", "--pretrain-epochs", "1", "--no-plots"]
    args = ["reproduce", "--days", "4", "--seeds", "0", "--workers", "1", "--format", "json"]
    assert main([*args, *tiny, "--storage", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["protocol"] == "paper" and out["seeds"] == [0]
    assert set(out["methods"]) == {"replay", "naive", "cumulative"}
    replay, cumulative = out["methods"]["replay"], out["methods"]["cumulative"]
    assert replay["f1_reported"] == 0.913 and cumulative["f1_reported"] == 0.930
    assert 0.0 <= replay["f1"] <= 1.0 and replay["f1_paper_metric"] is not None
    assert len(replay["query_pct"]) == 3 and replay["query_pct"][0] == 100.0
    # equal epochs: cumulative trains on everything, naive on today's frames only
    assert cumulative["sample_steps"] > out["methods"]["naive"]["sample_steps"] > 0
    # its runs live apart from other runs, and the base is shared beside them
    assert (tmp_path / "reproduce" / "pool").is_dir() and list((tmp_path / "base").glob("*.pt"))
    metrics = Pool(tmp_path / "reproduce").read("daily_metrics").to_pylist()
    assert sorted({(m["method"], m["day"]) for m in metrics}) == sorted(
        (m, d) for m in ("replay", "naive", "cumulative") for d in (1, 2, 3, 4)
    )
    assert all(m["f1_paper"] is not None for m in metrics)


@pytest.mark.slow
@pytest.mark.usefixtures("prefect_harness")
def test_reproduce_in_the_large_world_pairs_methods_and_sweeps_buffers(tmp_path, capsys):
    import json

    from flows.cli import main

    tiny = ["--frames-per-day", "10", "--image-size", "64", "--epochs", "1", "--threads", "1"]
    tiny += ["--embedder", "tfidf", "--holdout-frames", "0", "--energy-idle-s", "0"]
    tiny += ["--base", "scratch", "--no-plots", "--world", "large", "--buffer-size", "8"]
    args = ["reproduce", "--days", "1", "--seeds", "0,1", "--workers", "1", "--format", "json"]
    args += ["--methods", "replay,naive", "--buffer-sizes", "4,8"]
    assert main([*args, *tiny, "--storage", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["world"] == "large" and out["eval_days"] == [1, 1] and out["buffer_size"] == 8
    assert out["protocol"] == "large" and "holdout_f1" in out["methods"]["replay"]
    assert not {"f1_reported", "f1_paper"} & out["methods"]["replay"].keys()  # not the paper's
    assert out["paired_holdout"] == {}  # --holdout-frames 0: nothing held out to pair
    # day 1 is every room's first visit: no revisit day to score yet
    assert out["revisit"]["days"] == {"0": 0, "1": 0} and out["revisit"]["paired"] == {}
    assert out["buffer_sizes_revisit"]["8"] == {"replay": None, "naive": None}
    assert set(out["methods"]) == {"replay", "naive"} and set(out["paired"]) == {"naive"}
    assert out["versus_baseline"] == {} == out["revisit"]["versus_baseline"]  # no random run
    for p in out["paired"].values():
        assert p["n"] == 2 and p["lo"] <= p["diff"] <= p["hi"] and "replay" in p["words"]
    assert set(out["by_size"]) <= {"small", "large"} and out["by_size"]
    assert all(set(v) == {"replay", "naive"} for v in out["by_size"].values())
    assert len(out["by_floor"]) >= 1
    # a rare-item recall per method and seed (JSON keys are str; None: no rare item was seen)
    assert out["rare_recall"].keys() == {"replay", "naive"}
    assert all(v.keys() == {"0", "1"} for v in out["rare_recall"].values())
    # the sweep reruns only the buffered methods, under their own run ids
    assert out["buffer_sizes"].keys() == {"8", "4"} and out["buffer_sizes"]["4"].keys() == {
        "replay"
    }
    metrics = Pool(tmp_path / "reproduce-large").read("daily_metrics").to_pylist()
    assert {r["run_id"] for r in metrics} == {
        f"large-{m}-s{s}{b}"
        for s in (0, 1)
        for m, b in [("replay", ""), ("naive", ""), ("replay", "-b4")]
    }
    from vlmvac.pipeline.runs import run_config

    assert run_config(tmp_path / "reproduce-large", "large-replay-s1-b4").buffer_size == 4
    assert run_config(tmp_path / "reproduce-large", "large-replay-s1").buffer_size == 8


@pytest.mark.slow
@pytest.mark.usefixtures("prefect_harness")
def test_day_of_vision_replay_on_the_students_features(tmp_path, capsys):
    from flows.cli import main

    tiny = ["--frames-per-day", "10", "--image-size", "64", "--epochs", "1", "--threads", "1"]
    tiny += ["--embedder", "tfidf", "--holdout-frames", "0", "--energy-idle-s", "0"]
    tiny += ["--pretrain-frames", "16", "--pretrain-epochs", "1", "--storage", str(tmp_path)]
    args = ["day", "--day", "1", "--method", "vision-replay", "--image-features", "student"]
    assert main([*args, "--n-clusters", "3", *tiny]) == 0
    assert "'run_id': 'vision-replay-s0'" in capsys.readouterr().out
    buf = Pool(tmp_path).read("buffer", day=1).to_pylist()
    assert buf and len({b["cluster"] for b in buf}) == 3  # on the base student's features


@pytest.mark.slow
@pytest.mark.usefixtures("prefect_harness")
def test_nightly_with_html_links_the_report_in_an_artifact(tmp_path):
    from flows.day import nightly

    cfg = tiny_config(tmp_path, method="naive", holdout_frames=0)
    row = nightly(cfg.to_dict(), html=True)
    page = tmp_path / "report" / "report.html"
    assert row["day"] == 1 and page.read_text().lstrip().lower().startswith("<!doctype html")
    link = server_artifacts(keys=["naive-s0-html-report"])
    assert link and page.resolve().as_uri() in link[0].data
    # past --last-day a firing runs nothing: no day 2 in the pool
    assert nightly(cfg.to_dict(), last_day=1) == {"run_id": "naive-s0", "finished": 1}
    assert sorted(r["day"] for r in Pool(tmp_path).read("daily_metrics").to_pylist()) == [1]


@pytest.mark.slow
@pytest.mark.usefixtures("prefect_harness")
def test_no_plots_leaves_the_plots_out_of_each_days_artifact(tmp_path, capsys):
    """`vlmvac backfill --no-plots`: no PNG files, and each day's markdown artifact says that its
    plots are off instead of drawing them (with plots: tests/flows/test_prefect_ui.py)."""
    from flows.cli import main

    argv = ["backfill", "--days", "1", "--methods", "naive", "--workers", "1", *CLI_TINY]
    assert main([*argv, "--no-plots", "--storage", str(tmp_path)]) == 0
    md = server_artifacts(keys=["naive-s0-day-1-report"])[0]  # newest: this test's
    assert "naive-s0 day 1" in md.data and "Table I so far" in md.data
    assert "data:image/png" not in md.data and "Plots off for this run" in md.data
    assert not list((tmp_path / "report").glob("*.png"))  # the report's PNG files
    assert "plots:" not in capsys.readouterr().out


def test_a_progress_is_itself_in_its_own_process_and_quiet_in_another():
    """Dask pickles task parameters even for worker threads: the flow's Progress must come back
    as itself there, and in a worker process as one that draws no bars and tells nothing, but
    keeps the command's plots setting."""
    import pickle
    import subprocess
    import sys
    from pathlib import Path

    from flows.progress import Progress

    heard: list[tuple] = []
    progress = Progress(bars=True, listeners=[lambda *a: heard.append(a)], plots=False)
    back = pickle.loads(pickle.dumps(progress))
    assert back is progress
    back.day_done("replay-s0", 1, {"f1": 0.5})
    with progress.listening(lambda *a: heard.append(("artifact", *a))):
        progress.day_done("replay-s0", 2, None)
    progress.day_done("replay-s0", 3, None)
    assert heard == [
        ("replay-s0", 1, {"f1": 0.5}),
        ("replay-s0", 2, None),
        ("artifact", "replay-s0", 2, None),
        ("replay-s0", 3, None),
    ]
    code = "import pickle, sys; p = pickle.loads(sys.stdin.buffer.read()); print(p.bars, p)"
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run(
        [sys.executable, "-c", code], input=pickle.dumps(progress), capture_output=True, cwd=root
    )
    assert out.returncode == 0, out.stderr.decode()[-2000:]
    assert out.stdout.decode().split() == [
        "False",
        "Progress(bars=False,",
        "plots=False,",
        "listeners=0)",
    ]
