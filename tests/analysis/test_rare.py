"""Rare items: the categories in at most 2 rooms of a home, and the student's recall on them."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from tiny import tiny_config

from vlmvac.analysis.stats import compare, rare_recall, run_scored
from vlmvac.metrics.detection import evaluate
from vlmvac.pipeline.day import Day
from vlmvac.sources.world import Home, home_for, rare_categories
from vlmvac.types import AVOID, Detections, Label

ROOT = Path(__file__).resolve().parents[2]


def _home(items: dict[str, tuple[str, ...]], common: tuple[str, ...] = ("dust",)) -> Home:
    return Home("r", 1, tuple(items), tuple(items.items()), common, (4, 2, 1), "large")


def test_rare_categories_are_in_at_most_two_rooms():
    home = _home(
        {
            "oak": ("ring", "sock", "shoe", "dust"),  # a common category listed in a room too
            "tile": ("sock", "shoe"),
            "rug": ("shoe", "cable"),
        }
    )
    assert rare_categories(home) == {"ring", "sock", "cable"}  # shoe is in 3 rooms
    assert rare_categories(home, max_rooms=1) == {"ring", "cable"}
    assert rare_categories(_home({"oak": ("shoe",), "tile": ("shoe",), "rug": ("shoe",)})) == set()


def test_large_world_homes_have_rare_categories():
    # 12 rooms x 6 categories dealt from 30: every category is in 2 or 3 rooms
    for seed in (0, 1, 2):
        home = home_for(seed=seed, world="large")
        rare = rare_categories(home)
        rooms = {c: sum(c in items for _, items in home.items) for c in rare}
        assert len(rare) == 18 and set(rooms.values()) == {2}
        assert not rare & set(home.common)


def _lab(item: str, boxes: list) -> Label:
    return Label(
        item, "avoid", len(boxes), "oak", np.asarray(boxes, np.float32), np.full(len(boxes), AVOID)
    )


def _dets(boxes: list, scores: list) -> Detections:
    return Detections(
        np.asarray(boxes, np.float32).reshape(-1, 4),
        np.asarray(scores, np.float32),
        np.full(len(scores), AVOID),
    )


def test_rare_recall_counts_only_rare_items_at_the_gate():
    scored = [
        (_lab("ring", [[0, 0, 10, 10]]), _dets([[0, 0, 10, 10]], [0.95])),  # found
        (_lab("sock", [[0, 0, 10, 10]]), _dets([[0, 0, 10, 10]], [0.5])),  # below the gate
        (_lab("shoe", [[0, 0, 20, 20]]), _dets([], [])),  # missed, but not rare
    ]
    assert rare_recall(scored, {"ring", "sock"}) == pytest.approx(0.5)
    assert rare_recall(scored, {"ring", "sock"}, conf=0.4) == pytest.approx(1.0)
    assert rare_recall(scored, {"shoe"}) == 0.0
    assert rare_recall(scored, {"cable"}) is None  # rare, but never on the floor
    no_rare = _home({"oak": ("shoe",), "tile": ("shoe",), "rug": ("shoe",)})
    assert rare_recall(scored, rare_categories(no_rare)) is None


def test_compare_gives_each_runs_rare_recall(tmp_path):
    # conf 0 at the gate: every stored box counts, so the untrained student's recall is not just 0
    cfg = tiny_config(
        tmp_path, world="large", base="scratch", gate_threshold=0.0, holdout_frames=0, seed=1
    )
    Day.run(cfg, 1)
    rare = rare_categories(home_for(cfg.robot_id, cfg.seed, cfg.world))
    every = run_scored(tmp_path, cfg.run_id)
    scored = [(lab, d) for lab, d in every if lab.item in rare]
    assert len(scored) < len(every)  # day 1 shows rare items and others
    want = evaluate([d for _, d in scored], [lab for lab, _ in scored], conf=0.0).recall
    assert 0 < want < 1  # some rare items found and some missed: a wrong filter would show
    got = compare(tmp_path, [cfg], (1, 1))["rare_recall"]
    assert got == {cfg.method: {cfg.seed: pytest.approx(want)}}


def test_large_world_bench_prints_rare_recall():
    spec = importlib.util.spec_from_file_location("large_world", ROOT / "bench" / "large_world.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    rare = {"replay": {"0": 0.5, "1": 0.7}, "random": {"0": 0.4, "1": None}}
    lines = bench.rare_table(rare, [4, 30])
    assert "| method | seed 0 | seed 1 | mean |" in lines
    assert "| replay | 0.500 | 0.700 | 0.600 |" in lines
    assert "| random | 0.400 | - | 0.400 |" in lines
    assert bench.rare_table({}, [4, 30]) == []
    page = bench.markdown({"methods": {}, "eval_days": [4, 30], "rare_recall": rare})
    assert "Recall at the gate on rare items" in page and "| replay | 0.500 |" in page
