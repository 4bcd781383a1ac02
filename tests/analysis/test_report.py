import math

from vlmvac.analysis.report import render
from vlmvac.analysis.table1 import EVAL_DAYS, TableOne
from vlmvac.pool import Pool


def _row(method, seed, day, f1, queries, frames=100, energy=10.0, steps=1000):
    return {
        "run_id": f"{method}-s{seed}",
        "method": method,
        "seed": seed,
        "day": day,
        "room": "r",
        "f1": f1,
        "precision": f1,
        "recall": f1,
        "frames": frames,
        "queries": queries,
        "deferred": 0,
        "parse_errors": 0,
        "skipped": 0,
        "train_samples": 10,
        "train_steps": 1,
        "train_sample_steps": steps,
        "train_seconds": 1.0,
        "energy_j": energy,
        "energy_source": "estimate",
        "wall_seconds": 2.0,
    }


def test_table_one_numbers_on_known_rows():
    rows = [
        _row("replay", s, d, f1=0.1 * d + 0.05 * s, queries=100 - 10 * d)
        for s in (0, 1)
        for d in range(1, 10)
    ]
    rows += [_row("naive", 0, d, f1=0.5, queries=50, energy=4.0, steps=200) for d in range(1, 10)]
    table = TableOne.build(rows)
    assert table.window == EVAL_DAYS == (4, 9)
    replay, naive = table.row("replay"), table.row("naive")
    # replay: mean over days 4-9 of 0.1*d is 0.65 for seed 0 and 0.70 for seed 1
    assert math.isclose(replay.f1, 0.675)
    assert math.isclose(replay.f1_std, 0.05 / math.sqrt(2))  # sample std of (0.65, 0.70)
    assert math.isclose(replay.query_pct[0], 80.0)  # (90+80+70)/300
    assert math.isclose(replay.query_pct[2], 20.0)
    assert naive.f1_std == 0.0 and naive.energy_j_per_day == 4.0
    assert naive.train_sample_steps == 1800 and replay.train_sample_steps == 9000


def test_query_share_columns_are_thirds_of_a_long_run():
    from vlmvac.analysis.report import table_one_rows
    from vlmvac.analysis.table1 import query_blocks

    assert query_blocks(9) == query_blocks(2) == ((1, 3), (4, 6), (7, 9))
    assert query_blocks(30) == ((1, 10), (11, 20), (21, 30))
    assert query_blocks(10) == ((1, 3), (4, 7), (8, 10))
    rows = [_row("replay", 0, d, 0.5, queries=60 if d <= 10 else 0) for d in range(1, 31)]
    table = TableOne.build(rows, world="large")
    assert table.window == (4, 30)
    header, body = table_one_rows(table)
    assert header[2] == "F1 d4-30" and "query % d1-10" in header and "d21-30" in header
    assert body[0][header.index("query % d1-10")] == 60.0 and body[0][header.index("d11-20")] == 0
    got = table.to_json([0])["methods"]["replay"]
    assert got["query_pct"] == [60.0, 0.0, 0.0] and got["query_pct_days"][2] == [21, 30]


def test_render_writes_plots_and_says_when_empty(tmp_path):
    assert "no daily_metrics" in render(tmp_path)
    pool = Pool(tmp_path)
    for d in range(1, 4):
        pool.write_day("daily_metrics", "replay-s0", d, [_row("replay", 0, d, 0.5, 10)])
    text = render(tmp_path)
    assert "Table I" in text and "replay" in text
    for name in ("f1_per_day.png", "energy_per_day.png", "queries_per_day.png"):
        assert (tmp_path / "report" / name).stat().st_size > 1000


def test_forgetting_from_holdout_rows():
    import numpy as np

    from vlmvac.analysis.forgetting import accuracy_matrix

    def h(day, room, f1):
        return {
            "run_id": "naive-s0",
            "method": "naive",
            "seed": 0,
            "day": day,
            "room": room,
            "f1": f1,
        }

    holdout = [h(1, "gray", 0.5), h(2, "gray", 0.3), h(2, "wood", 0.6)]
    a, rooms = accuracy_matrix(holdout, "naive-s0")
    assert rooms == ["gray", "wood"]
    np.testing.assert_allclose(a, [[0.5, np.nan], [0.3, 0.6]])
    rows = [_row("naive", 0, d, 0.5, 10) for d in (1, 2)]
    s = TableOne.build(rows, holdout=holdout).rows[0]
    assert math.isclose(s.forgetting, 0.2) and math.isclose(s.bwt, -0.2)
    assert math.isclose(s.holdout_f1, 0.45)
