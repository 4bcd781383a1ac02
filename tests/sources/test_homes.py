"""Each robot's home: robot-0's is the paper's to the bit, others draw their own floors and items."""

import hashlib
from collections import Counter

from vlmvac.sources import make_source
from vlmvac.sources.world import ROOM_ITEMS, ROOMS, home_for, make_frames
from vlmvac.sources.world.paper.items import COMMON

# sha256 of the world's frames (ids, rooms, pixels, truth) before homes existed (commit 99db9be)
DAYS_DIGEST = "8e9d7bfffe8076eaca6e3463c21ad2f425eda239e95ece12127543e9dd1672ef"
HOLDOUT_DIGEST = "ba7a279514e84e77cef4abf9e6755092283220432224395bbfcce5e37b89d962"


def _digest(frames, room: bool = True) -> str:
    h = hashlib.sha256()
    for f in frames:
        h.update(f.frame_id.encode())
        if room:
            h.update(f.room.encode())
        h.update(f.image.tobytes())
        h.update(repr(f.truth).encode())
    return h.hexdigest()


def test_robot_zero_frames_are_unchanged():
    src = make_source("world", 0, 12, 64)  # a default run's source: robot-0
    assert src.home == home_for("robot-0", 0)
    assert _digest(f for day in (1, 2, 3, 4) for f in src.load_day(day).frames) == DAYS_DIGEST
    held = [f for r in ROOMS for f in make_frames(0, r, 6, 64, tag=f"holdout-{r}")]
    assert _digest(held, room=False) == HOLDOUT_DIGEST


def test_robot_zero_lives_in_the_papers_home():
    home = home_for("robot-0", 3)
    assert home.world_seed == 3 and home.floors == ROOMS and dict(home.items) == ROOM_ITEMS


def test_robots_have_their_own_homes():
    homes = [home_for(f"robot-{i}", 0) for i in range(4)]
    assert len({h.world_seed for h in homes}) == 4
    assert len({(h.floors, h.items) for h in homes}) == 4  # floor order or items differ
    assert home_for("robot-1", 0) == home_for("robot-1", 0)  # seeded by the robot's id
    for h in homes:
        assert sorted(h.floors) == sorted(ROOMS)
        for _room, items in h.items:
            assert len(set(items)) == 4 and not set(items) & set(COMMON)


def test_a_robots_days_follow_its_home():
    src = make_source("world", 0, 40, 64, robot_id="robot-2")
    home = src.home
    for day in (1, 2, 3):
        frames = src.load_day(day).frames
        room = home.room_for_day(day)
        assert {f.room for f in frames} == {room}
        seen = Counter(f.truth.item for f in frames)
        assert set(seen) == set(COMMON) | set(home.room_items(room))
        assert src.truth(frames[5].frame_id) is not None
    assert (
        src.load_day(1).frames[0].frame_id
        != make_source("world", 0, 40, 64).load_day(1).frames[0].frame_id
    )
