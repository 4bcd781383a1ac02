"""Table I is one model: the text, markdown and HTML renderings and the JSON read the same cells."""

import html
import math
import re

import pytest

from vlmvac.analysis.artifacts import table_one_markdown
from vlmvac.analysis.html import table_one_html
from vlmvac.analysis.report import table_one, table_one_rows
from vlmvac.analysis.table1 import MISSING, PAPER_F1, TableOne, cell, pm


def _row(method, seed, day, f1, paper=None):
    return {
        "run_id": f"{method}-s{seed}",
        "method": method,
        "seed": seed,
        "day": day,
        "f1": f1,
        "f1_paper": paper,
        "frames": 10,
        "queries": 5 if day <= 15 else 0,
        "train_sample_steps": 100,
        "train_seconds": 1.0,
        "energy_j": 2.0,
        "energy_source": "estimate",
    }


def _rows(days=30):
    rows = [
        _row("replay", s, d, 0.5 + 0.1 * s, 0.4 + 0.1 * s)
        for s in (0, 1)
        for d in range(1, days + 1)
    ]
    return rows + [_row("naive", 0, d, 0.2 if d >= 4 else 0.9) for d in range(1, days + 1)]


def test_pm_is_mean_plus_minus_std_with_one_missing_mark():
    assert pm(0.5, 0.0125) == "0.500 ± 0.013"
    assert pm(0.5, None) == pm(0.5, float("nan")) == "0.500"
    assert pm(None, 0.1) == pm(float("nan"), 0.1) == MISSING == "-"


def test_a_cell_is_written_one_way():
    assert cell(None) == cell(float("nan")) == MISSING
    assert cell(0.12345) == "0.123" and cell(99.9994) == "99.999" and cell(1234.5) == "1234"
    assert cell(3) == "3" and cell("a|b") == "a|b" and cell(True) == "True"


def test_every_rendering_writes_table_ones_cells_with_cell():
    table = TableOne.build([{**r, "energy_j": 1234.5 + r["seed"]} for r in _rows(9)])
    text = {line.split()[0]: line for line in table_one(table).splitlines()[2:]}
    md = {line.split(" | ")[0][2:]: line for line in table_one_markdown(table).splitlines()[2:]}
    page = table_one_html(table)
    for r in table.rows:
        energy, holdout = cell(r.energy_j_per_day), cell(r.holdout_f1)
        assert energy.isdigit() and holdout == MISSING, (energy, holdout)
        assert f" {energy} " in text[r.method] and f"| {energy} |" in md[r.method]
        assert md[r.method].endswith(f"| {holdout} |")
        assert text[r.method].endswith(f" {holdout}")  # no value: "-" in every rendering
        tds = re.search(f'<tr data-method="{r.method}">(.*?)</tr>', page).group(1)
        assert f">{energy}</td>" in tds and tds.endswith(f">{holdout}</td>")


def test_every_rendering_takes_the_window_and_names_from_the_model():
    table = TableOne.build(_rows(30))
    assert table.window == (4, 30) and table.query_blocks == ((1, 10), (11, 20), (21, 30))
    replay = table.row("replay")
    assert math.isclose(replay.f1, 0.55) and math.isclose(replay.f1_std, math.sqrt(0.005))
    assert replay.f1_paper == pytest.approx(0.45) and replay.query_pct == (50.0, 25.0, 0.0)
    assert math.isclose(table.row("naive").f1, 0.2)  # days 1-3 lie outside the window
    header, _ = table_one_rows(table)
    md = table_one_markdown(table).splitlines()[0]
    page = table_one_html(table)
    for name in ("F1 d4-30", "F1 paper-metric", "F1 reported", "query % d1-10", "d21-30"):
        assert name in header and f"| {name} |" in md and f"<th>{name}</th>" in page
    assert "d4-9" not in md + page + table_one(table)
    # spreads: one `pm` cell in markdown and HTML, the std in its own column in text
    assert f"| {pm(replay.f1, replay.f1_std)} |" in table_one_markdown(table)
    assert f'<td class="num f1">{pm(replay.f1, replay.f1_std)}</td>' in page
    assert header[header.index("F1 d4-30") + 1] == "+-std"
    # naive has no paper metric: the same mark everywhere
    assert f"| {MISSING} |" in table_one_markdown(table)
    assert re.search(rf'<td class="num f1-paper">{MISSING}</td>', page)


def test_the_papers_numbers_only_beside_the_papers_world():
    paper = TableOne.build(_rows(9))
    got = paper.to_json([0, 1])
    assert got["protocol"] == "paper" and got["seeds"] == [0, 1]
    replay = got["methods"]["replay"]
    assert replay["f1_reported"] == PAPER_F1["replay"] == 0.913 and "f1_paper" not in replay
    assert replay["f1_paper_metric"] == pytest.approx(0.45) and replay["f1"] == pytest.approx(0.55)
    assert "F1 reported" in table_one_rows(paper)[0] and "F1 reported" in paper.legend()

    # a fleet's robots past robot-0 live in homes of their own: not the paper's numbers either
    fleet = [{**r, "robot_id": "robot-1"} for r in _rows(9)] + _rows(9)
    got = TableOne.build(fleet).to_json([0, 1])
    assert got["protocol"] == "paper-fleet"
    assert all("f1_reported" not in m for m in got["methods"].values())
    assert TableOne.build([{**r, "robot_id": "robot-0"} for r in _rows(9)]).world == "paper"

    large = TableOne.build(_rows(30), world="large")
    got = large.to_json([0, 1])
    assert got["protocol"] == "large"
    assert all("f1_reported" not in m and "f1_paper" not in m for m in got["methods"].values())
    assert all(r.f1_reported is None for r in large.rows)
    assert "F1 reported" not in table_one_rows(large)[0] + [large.legend()]
    assert "F1 reported" not in table_one_markdown(large) + table_one_html(large)
    assert "F1 paper-metric" in large.legend()


def _scored(method, seed, day, teacher_f1, iou, queries, audits=0):
    r = _row(method, seed, day, 0.5)
    r.update(
        queries=queries,
        audits=audits,
        teacher_f1=teacher_f1,
        teacher_box_iou=iou,
        teacher_naming_inconsistency=0.1 * day,
        teacher_hallucination=None,
    )
    return r


SIMULATED = {"teacher": "simulated", "teacher_profile": "default", "teacher_error_scale": 1.0}
SIMULATED["teacher_has_profile"] = True  # as the simulated teacher's days store it


def test_the_teachers_scorecard_is_weighted_by_its_answers_over_every_day():
    rows = [
        _scored("replay", 0, 1, 0.6, 0.7, queries=8, audits=2),  # day 1: outside Table I's window
        _scored("replay", 0, 5, 0.9, 0.9, queries=5),
        _scored("naive", 0, 5, 0.8, None, queries=0, audits=5),
    ]
    setups = {r["run_id"]: SIMULATED for r in rows}
    table = TableOne.build(rows, setups=setups)
    got = table.to_json([0])["teacher"]
    assert got["profile"] == "default" and got["teacher"] == "simulated" and got["days"] == [1, 5]
    assert got["f1_vs_truth"] == pytest.approx(round((0.6 * 10 + 0.9 * 5 + 0.8 * 5) / 20, 4))
    assert got["box_iou_median"] == pytest.approx(round((0.7 * 10 + 0.9 * 5) / 15, 4))
    assert got["naming_inconsistency"] == pytest.approx(round((0.1 * 10 + 0.5 * 10) / 20, 4))
    assert got["hallucination"] is None  # every day's column is null: never invented
    words = (
        f"teacher: simulated, profile default; its labels score F1 {got['f1_vs_truth']:.3f} "
        f"vs truth, box IoU median {got['box_iou_median']:.3f}"
    )
    assert words in table.caption() and table.caption().startswith(table.legend())


def test_a_teacher_without_truth_has_null_scores_and_says_so():
    rows = [_scored("replay", 0, d, None, None, queries=5) for d in (1, 2)]
    for r in rows:
        r["teacher_naming_inconsistency"] = None
    openai = {**SIMULATED, "teacher": "openai", "teacher_has_profile": False}
    table = TableOne.build(rows, setups={"replay-s0": openai})
    got = table.to_json([0])["teacher"]
    assert got["teacher"] == "openai" and got["profile"] is None
    assert all(got[k] is None for k in ("f1_vs_truth", "box_iou_median", "hallucination"))
    assert "teacher: openai; its labels are not scored" in table.caption()
    # rows without the columns and no registered run: the caption is the legend alone
    assert TableOne.build(_rows(9)).caption() == TableOne.build(_rows(9)).legend()
    assert TableOne.build(_rows(9)).to_json([0])["teacher"]["f1_vs_truth"] is None


def test_a_scaled_profile_is_named_with_its_scale():
    rows = [_scored("replay", 0, 1, 0.5, 0.5, queries=1)]
    table = TableOne.build(rows, setups={"replay-s0": {**SIMULATED, "teacher_error_scale": 0.5}})
    assert "teacher: simulated, profile default x0.5;" in table.caption()
    assert table.to_json([0])["teacher"]["error_scale"] == 0.5


def test_every_rendering_carries_the_teachers_caption(tmp_path):
    import json

    from vlmvac.analysis.artifacts import final_markdown
    from vlmvac.analysis.html import build_html
    from vlmvac.analysis.load import build_table, load_metrics
    from vlmvac.analysis.report import render
    from vlmvac.pool import Pool

    pool = Pool(tmp_path)
    for d in (1, 2):
        row = _scored("replay", 0, d, 0.7 + 0.1 * d, 0.8, queries=4)
        row.update(room="kitchen", precision=0.5, recall=0.5, train_samples=3, deferred=0)
        row.update(parse_errors=0, train_steps=1, wall_seconds=1.0)
        stored = {k: v for k, v in row.items() if k not in ("run_id", "day")}
        pool.write_day("daily_metrics", "replay-s0", d, [stored])
    pool.write_day(
        "runs",
        "replay-s0",
        0,
        [{"method": "replay", "seed": 0, "config_json": json.dumps(SIMULATED)}],
    )
    table = build_table(tmp_path, load_metrics(tmp_path))
    caption = table.caption()
    assert "teacher: simulated, profile default; its labels score F1 0.850 vs truth" in caption
    assert caption in render(tmp_path, plots=False)
    assert caption in final_markdown(tmp_path, "t")
    page = build_html(tmp_path)
    assert html.escape(caption, quote=True) in page
    # the per-day teacher table: one row per day, the scorecard's values
    assert '<table id="teacher-per-day">' in page and '<td class="num">0.900</td>' in page
