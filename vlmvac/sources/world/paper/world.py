"""The paper's world: which items are in which room, a day's frames per category, each robot's
home, and its `World` (which draws one frame).

robot-0 lives in the paper's own home (bit-identical frames); every other robot's home is drawn
from its id: the floors in another order, and 4 of the 9 room-specific categories of the
catalogue per room (the 3 common ones are in every room).
"""

from __future__ import annotations

import zlib

import numpy as np

from vlmvac.config import DEFAULT_ROBOT
from vlmvac.sources.world.home import Home
from vlmvac.sources.world.paper.floors import ROOMS, floor_view
from vlmvac.sources.world.paper.items import ACTION, CATEGORIES, COMMON, DRAWERS, FULL_FRAME
from vlmvac.sources.world.paper.names import FLOOR_SYNONYMS, ITEM_SYNONYMS
from vlmvac.sources.world.spec import World

ROOM_ITEMS = {
    "gray carpet": ("pet feces", "ring", "chair leg", "socks"),
    "wooden floor": ("puzzle piece", "paperclip", "USB drive", "nails"),
    "zigzag carpet": ("lego", "puzzle piece", "ring", "USB drive"),
}
COMMON_FRAMES, SPECIFIC_FRAMES, SPREAD = 50, 30, 5
SPECIFIC_PER_ROOM = 4


def paper_home(seed: int = 0) -> Home:
    """The paper's home: gray carpet, wooden floor, zigzag carpet and their items."""
    frames = (COMMON_FRAMES, SPECIFIC_FRAMES, SPREAD)
    return Home(DEFAULT_ROBOT, seed, ROOMS, tuple(ROOM_ITEMS.items()), COMMON, frames)


def robot_home(robot_id: str, seed: int = 0) -> Home:
    """The paper-world home of `robot_id` (robot-0: the paper's, seed unchanged)."""
    if robot_id == DEFAULT_ROBOT:
        return paper_home(seed)
    key = zlib.crc32(robot_id.encode())
    rng = np.random.default_rng([key, 9])  # the layout depends on the robot only, not the seed
    floors = tuple(ROOMS[i] for i in rng.permutation(len(ROOMS)))
    specific = [c for c in CATEGORIES if c not in COMMON]
    items = tuple(
        (
            room,
            tuple(specific[i] for i in sorted(rng.choice(len(specific), SPECIFIC_PER_ROOM, False))),
        )
        for room in ROOMS
    )
    world_seed = zlib.crc32(f"{robot_id}/{seed}".encode())
    frames = (COMMON_FRAMES, SPECIFIC_FRAMES, SPREAD)
    return Home(robot_id, world_seed, floors, items, COMMON, frames)


PAPER = World(
    "paper",
    ROOMS,
    CATEGORIES,
    ACTION,
    ITEM_SYNONYMS,
    FLOOR_SYNONYMS,
    robot_home,
    floor_view,
    DRAWERS,
    FULL_FRAME,
)
