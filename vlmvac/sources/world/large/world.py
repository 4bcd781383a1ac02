"""The large world (`--world large`): 12 floors, 33 categories, rooms that recur irregularly.

A home of the large world has all 12 floors of `floors.py` as its rooms. Over its 30 days
(repeated past day 30) every room is visited 2 or 3 times, and two visits of a room are at
least `MIN_GAP` days apart, so a room's frames are always 5 or more full days (1,350+ frames at
270 a day) old when it comes back: a 300-frame buffer cannot hold the history. Each room shows
the 3 common categories and 6 of the other 30, dealt so every category is in 2 or 3 rooms and
every room has debris to suck and small and large items to avoid. All of it follows from
(robot_id, seed); nothing here was tuned on a measured run.
"""

from __future__ import annotations

import zlib

import numpy as np

from vlmvac.sources.world.home import Home
from vlmvac.sources.world.large.floors import LARGE_FLOORS, large_floor_view
from vlmvac.sources.world.large.items import (
    LARGE_ACTION,
    LARGE_CATEGORIES,
    LARGE_DRAWERS,
    LARGE_FULL_FRAME,
    LARGE_SIZE,
)
from vlmvac.sources.world.large.names import LARGE_FLOOR_SYNONYMS, LARGE_ITEM_SYNONYMS
from vlmvac.sources.world.spec import World

LARGE_DAYS = 30
MIN_GAP = 6  # days from one visit of a room to its next
LARGE_COMMON = ("crumbs", "dust", "NONE")
LARGE_SPECIFIC_PER_ROOM = 6
LARGE_FRAMES = (40, 25, 5)  # common, specific, spread: 3 x 40 + 6 x 25 = 270 frames a day

_SCHEDULE_KEY, _ITEMS_KEY = 1, 2


def _rng(robot_id: str, seed: int, key: int) -> np.random.Generator:
    return np.random.default_rng([zlib.crc32(robot_id.encode()), seed, 13, key])


def visit_schedule(
    rng: np.random.Generator,
    rooms: tuple[str, ...] = LARGE_FLOORS,
    days: int = LARGE_DAYS,
    min_gap: int = MIN_GAP,
) -> tuple[str, ...]:
    """The room of each day: every room 2 or 3 times, visits of a room >= min_gap days apart.

    A seeded greedy draw (a room that has more visits left is likelier), redrawn until it fits.
    """
    n = len(rooms)
    if days < 2 * n:
        raise ValueError(f"{days} days cannot visit {n} rooms twice each")
    for _attempt in range(1000):
        visits = np.full(n, days // n)
        visits[rng.permutation(n)[: days - visits.sum()]] += 1
        last = np.full(n, -(10**6))
        out: list[int] = []
        for d in range(days):
            ok = np.flatnonzero((visits > 0) & (d - last >= min_gap))
            if not len(ok):
                break
            w = visits[ok].astype(np.float64) ** 2
            r = int(ok[rng.choice(len(ok), p=w / w.sum())])
            out.append(r)
            visits[r] -= 1
            last[r] = d
        if len(out) == days:
            return tuple(rooms[r] for r in out)
    raise RuntimeError("no schedule fits; lower min_gap")


def _room_items(rng: np.random.Generator, rooms: tuple[str, ...]) -> tuple:
    """6 specific categories per room, every non-common category in 2 or 3 rooms, each room with
    a suck category and small and large avoid items."""
    pool = [c for c in LARGE_CATEGORIES if c not in LARGE_COMMON]
    k = LARGE_SPECIFIC_PER_ROOM
    for _attempt in range(10000):
        deal = np.concatenate(
            [rng.permutation(len(pool)) for _ in range(-(-len(rooms) * k // len(pool)))]
        )
        deal = deal[: len(rooms) * k].reshape(len(rooms), k)
        items = [tuple(pool[i] for i in sorted(row)) for row in deal]
        if all(_good_room(row) for row in items):
            return tuple(zip(rooms, items, strict=True))
    raise RuntimeError("no item deal fits")


def _good_room(items: tuple[str, ...]) -> bool:
    kinds = {(LARGE_ACTION[c], LARGE_SIZE[c]) for c in items}
    return (
        len(set(items)) == len(items)
        and {
            ("avoid", "small"),
            ("avoid", "large"),
        }
        <= kinds
        and any(LARGE_ACTION[c] == "suck" for c in items)
    )


def large_home(robot_id: str, seed: int) -> Home:
    """The large-world home of `robot_id` for seed `seed`: its schedule and items follow from both."""
    visits = visit_schedule(_rng(robot_id, seed, _SCHEDULE_KEY))
    floors = tuple(dict.fromkeys(visits))  # in order of first visit
    items = _room_items(_rng(robot_id, seed, _ITEMS_KEY), LARGE_FLOORS)
    world_seed = zlib.crc32(f"large/{robot_id}/{seed}".encode())
    return Home(robot_id, world_seed, floors, items, LARGE_COMMON, LARGE_FRAMES, "large", visits)


LARGE = World(
    "large",
    LARGE_FLOORS,
    LARGE_CATEGORIES,
    LARGE_ACTION,
    LARGE_ITEM_SYNONYMS,
    LARGE_FLOOR_SYNONYMS,
    large_home,
    large_floor_view,
    LARGE_DRAWERS,
    LARGE_FULL_FRAME,
    LARGE_SIZE,
)
