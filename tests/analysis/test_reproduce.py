"""`vlmvac reproduce`'s results: Table I of its own runs, read from the storage."""

from report_pool import f1_of, make_report_pool

from vlmvac.analysis.reproduce import reproduce_results
from vlmvac.config import RunConfig
from vlmvac.pipeline.backends import report_traits


def test_table_one_of_the_runs_asked_for_only(tmp_path):
    root = make_report_pool(tmp_path / "pool")
    cfg = RunConfig.from_dict({"storage": str(root)})
    runs = [
        RunConfig.from_dict({"storage": str(root), "method": m, "seed": 1, "run_id": ""})
        for m in ("replay", "naive")
    ]
    table, extra = reproduce_results(cfg, runs)
    assert extra == {}  # the paper's world: Table I alone
    assert table.window == (4, 9) and [r.method for r in table.rows] == ["naive", "replay"]
    replay = table.row("replay")
    # seed 1 only (seed 0 is in the storage too): its day 4, no spread over one seed
    assert replay.seeds == 1 and replay.f1 == f1_of("replay", 1, 4) and replay.f1_std == 0.0
    assert table.to_json([1])["methods"]["replay"]["f1_reported"] == 0.913


def test_the_json_names_the_runs_teacher_and_scores_it_over_every_day(tmp_path):
    from vlmvac.pool import Pool

    root = make_report_pool(tmp_path / "pool")
    pool = Pool(root)
    for day, f1 in ((1, 0.6), (4, 0.8)):
        row = pool.read("daily_metrics", run_id="replay-s1", day=day).to_pylist()
        row = [{**row[0], "teacher_f1": f1, "teacher_box_iou": 0.7}]
        pool.write_day("daily_metrics", "replay-s1", day, row)
    cfg = RunConfig.from_dict({"storage": str(root), "teacher_profile": "oracle"})
    runs = [RunConfig.from_dict({**cfg.to_dict(), "method": "replay", "seed": 1, "run_id": ""})]
    teacher = reproduce_results(cfg, runs, traits=report_traits)[0].to_json([1])["teacher"]
    # the registered config holds no teacher field: the asked-for config and its traits name it
    assert (teacher["teacher"], teacher["profile"], teacher["days"]) == (
        "simulated",
        "oracle",
        [1, 4],
    )
    # days 1 and 4 each scored 10 answers; days 2-3 have no teacher_* values
    assert teacher["f1_vs_truth"] == 0.7 and teacher["box_iou_median"] == 0.7
    assert teacher["hallucination"] is None
