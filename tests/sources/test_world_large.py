"""The large world (`--world large`): its catalogue, its schedule, its frames and a tiny day."""

from collections import Counter

import numpy as np
import pytest
from tiny import tiny_config

from vlmvac.pipeline.day import Day
from vlmvac.pool import Pool
from vlmvac.sources import make_source
from vlmvac.sources.world import home_for
from vlmvac.sources.world.large.floors import FLOOR_KIND, FLOOR_PATTERNED, LARGE_FLOORS
from vlmvac.sources.world.large.items import (
    LARGE_ACTION,
    LARGE_CATEGORIES,
    LARGE_FINISH,
    LARGE_SIZE,
)
from vlmvac.sources.world.large.names import LARGE_FLOOR_SYNONYMS, LARGE_ITEM_SYNONYMS
from vlmvac.sources.world.large.world import LARGE_COMMON, LARGE_DAYS, MIN_GAP, visit_schedule
from vlmvac.sources.world.pretrain import PRETRAIN_CATEGORIES, PRETRAIN_FLOORS
from vlmvac.teacher.simulated import (
    SimulatedVLM,
    canonical_floor,
    canonical_item,
)


def test_catalogue_sizes_and_kinds():
    assert len(LARGE_FLOORS) >= 10 and len(set(LARGE_FLOORS)) == len(LARGE_FLOORS)
    assert set(FLOOR_KIND.values()) == {"carpet", "wood", "tile", "rug"}
    assert FLOOR_PATTERNED and set(LARGE_FLOORS) - FLOOR_PATTERNED  # patterned and plain
    items = [c for c in LARGE_CATEGORIES if c != "NONE"]
    assert len(items) >= 30 and len(set(LARGE_CATEGORIES)) == len(LARGE_CATEGORIES)
    assert {LARGE_SIZE[c] for c in items} == {"small", "large"}
    assert {LARGE_ACTION[c] for c in items} == {"suck", "avoid"}
    assert {LARGE_FINISH[c] for c in items} == {"shiny", "dull"}
    # the pretraining world stays disjoint from the evaluation worlds
    assert not set(LARGE_FLOORS) & set(PRETRAIN_FLOORS)
    assert not set(LARGE_CATEGORIES) & set(PRETRAIN_CATEGORIES)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_room_recurs_after_a_long_gap(seed):
    home = home_for("robot-0", seed, "large")
    days = [home.room_for_day(d) for d in range(1, LARGE_DAYS + 1)]
    assert set(days) == set(LARGE_FLOORS)
    for room in LARGE_FLOORS:
        seen = [d for d, r in enumerate(days, 1) if r == room]
        assert len(seen) in (2, 3)
        assert min(np.diff(seen)) >= MIN_GAP  # >= 5 other days (1,350 frames) between visits
    assert home.room_for_day(LARGE_DAYS + 1) == days[0]  # past day 30 the schedule repeats
    gaps = {g for r in LARGE_FLOORS for g in np.diff([d for d, x in enumerate(days) if x == r])}
    assert len(gaps) > 3  # irregular, not a fixed cycle


def test_schedule_and_items_are_seeded():
    a, b = home_for("robot-0", 0, "large"), home_for("robot-0", 0, "large")
    assert a == b
    assert home_for("robot-0", 1, "large").visits != a.visits
    assert home_for("robot-1", 0, "large").visits != a.visits
    assert a.world_seed != home_for("robot-0", 0).world_seed  # frame ids never the paper's
    assert visit_schedule(np.random.default_rng(5)) == visit_schedule(np.random.default_rng(5))


def test_room_items_cover_the_catalogue():
    home = home_for("robot-0", 0, "large")
    items = dict(home.items)
    assert set(items) == set(LARGE_FLOORS)
    dealt = Counter(c for row in items.values() for c in row)
    assert set(dealt) | set(LARGE_COMMON) == set(LARGE_CATEGORIES)
    assert set(dealt.values()) <= {2, 3}
    for row in items.values():
        assert len(set(row)) == 6 and not set(row) & set(LARGE_COMMON)
        assert {LARGE_SIZE[c] for c in row if LARGE_ACTION[c] == "avoid"} == {"small", "large"}


def test_large_day_frames_carry_size_and_follow_the_home():
    src = make_source("world", 0, 30, 64, world="large")
    home = src.home
    frames = src.load_day(2).frames
    assert {f.room for f in frames} == {home.room_for_day(2)}
    assert {f.truth.item for f in frames} == set(LARGE_COMMON) | set(
        home.room_items(home.room_for_day(2))
    )
    for f in frames:
        assert (
            f.truth.size == LARGE_SIZE[f.truth.item]
            and f.truth.action == LARGE_ACTION[f.truth.item]
        )
    again = src.truth(frames[7].frame_id)
    assert again.item == frames[7].truth.item and np.array_equal(again.boxes, frames[7].truth.boxes)
    assert make_source("world", 0, 30, 64).load_day(2).frames[0].truth.size is None  # paper's


def test_teacher_names_large_items_and_floors_many_ways():
    assert set(LARGE_ITEM_SYNONYMS) == set(LARGE_CATEGORIES)
    assert set(LARGE_FLOOR_SYNONYMS) == set(LARGE_FLOORS)
    for c, names in LARGE_ITEM_SYNONYMS.items():
        assert all(canonical_item(n) == c for n in names)
    for f, names in LARGE_FLOOR_SYNONYMS.items():
        assert len(names) >= 3 and all(canonical_floor(n) == f for n in names)
    frames = make_source("world", 0, 60, 64, world="large").load_day(1).frames
    vlm = SimulatedVLM(0, 0.0, "large")
    said = [vlm.answer(f).split(",") for f in frames]
    assert len({s[0].strip().lower() for s in said}) > len({f.truth.item for f in frames})
    assert len({s[-1].strip(" .").lower() for s in said}) >= 2
    assert [vlm.answer(f) for f in frames] == [
        SimulatedVLM(0, 0.0, "large").answer(f) for f in frames
    ]


def test_a_tiny_large_world_day_runs_end_to_end(tmp_path):
    cfg = tiny_config(
        tmp_path, world="large", base="scratch", holdout_frames=4, teacher_profile="oracle"
    )
    assert cfg.run_id == "large-replay-s0"
    home = home_for("robot-0", 0, "large")
    row = Day.run(cfg, 1)
    assert row["room"] == home.room_for_day(1) and row["frames"] == 14
    assert row["teacher_f1"] is not None  # world frames: the teacher is scored against truth
    pool = Pool(tmp_path)
    exp = pool.read("experiences", run_id=cfg.run_id).to_pylist()
    # an answer naming the wrong item gets only sub-threshold boxes: no_box, never a label
    assert exp and all(r["status"] in ("ok", "no_box") for r in exp)
    assert sum(r["status"] == "ok" for r in exp) >= 0.75 * len(exp)
    assert pool.read("holdout_metrics", run_id=cfg.run_id).num_rows == 1


# sha256 of the simulated teacher's answers on paper-world frames before the large world existed
PAPER_ANSWERS_DIGEST = "b2c75784d13f2050073e213e57d26602a316da85ee9046028c424ceed9444214"


def test_the_paper_world_is_unchanged():
    import hashlib

    assert tiny_config("x").world == "paper" and tiny_config("x").run_id == "replay-s0"
    assert home_for("robot-0", 0, "paper") == home_for("robot-0", 0)
    frames = [f for d in (1, 2, 3) for f in make_source("world", 0, 20, 32).load_day(d).frames]
    answers = "\n".join(SimulatedVLM(0, 0.5).answer(f) for f in frames)  # errors drawn too
    assert hashlib.sha256(answers.encode()).hexdigest() == PAPER_ANSWERS_DIGEST
