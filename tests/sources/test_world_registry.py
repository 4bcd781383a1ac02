"""A world added as the README says: a `World` record and one registry line, then `--world`."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
from tiny import tiny_config

from vlmvac.pipeline.backends import check
from vlmvac.pipeline.day import Day
from vlmvac.pool import Pool
from vlmvac.sources.world import PAPER, WORLDS
from vlmvac.sources.world.home import Home
from vlmvac.teacher.simulated import canonical_item

FLOORS = ("gray carpet", "wooden floor")
ITEMS = (("gray carpet", ("ring",)), ("wooden floor", ("nails",)))


def _mini_home(robot_id: str, seed: int) -> Home:
    return Home(robot_id, seed, FLOORS, ITEMS, ("crumbs",), (4, 5, 1), world="mini")


CATEGORIES = ("crumbs", "NONE", "ring", "nails")
MINI = replace(
    PAPER,
    name="mini",
    floors=FLOORS,
    categories=CATEGORIES,
    item_names={**{c: PAPER.item_names[c] for c in CATEGORIES}, "nails": ("nails", "tacks")},
    make_home=_mini_home,
)


@pytest.mark.slow
def test_a_world_registered_in_one_line_runs_its_own_rooms_and_items(
    tmp_path: Path, monkeypatch
) -> None:
    monkeypatch.setitem(WORLDS, "mini", MINI)
    quick = dict(base="scratch", holdout_frames=0, teacher_profile="oracle")
    cfg = check(tiny_config(tmp_path, world="mini", **quick))
    assert cfg.run_id == "mini-replay-s0"  # not the default world's run
    for day in (1, 2):
        Day.run(cfg, day)
    frames = Pool(tmp_path).read("frames", run_id=cfg.run_id).to_pylist()
    by_day = {d: {f["room"] for f in frames if f["day"] == d} for d in (1, 2)}
    assert by_day == {1: {"gray carpet"}, 2: {"wooden floor"}}
    answers = Pool(tmp_path).read("experiences", run_id=cfg.run_id).to_pylist()
    items = {canonical_item(r["item"]) for r in answers if r["item"]}
    assert items <= {"crumbs", "ring", "nails", "NONE"} and {"ring", "nails"} <= items
    assert canonical_item("tacks") == "nails"  # the teacher's names, from the record
