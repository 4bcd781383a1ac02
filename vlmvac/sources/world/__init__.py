"""The synthetic household world: each robot's home, its days and their camera frames.

A world is a folder of floors, items and homes: `paper/` (the paper's 3 rooms and 12 categories),
`large/` (12 floors, 33 categories, rooms that recur irregularly) and `pretrain/` (the
pretraining world, disjoint from both). Each run world registers its `World` (`spec.py`) in
`WORLDS` with one line; `--world` names one. Shared by every world: `textures.py` and `camera.py`
(floor views, light, sensor), `sprites.py` (drawing items), `render.py` (one frame), `home.py`
and `schedule.py` (a robot's home and its days), `mosaic.py` (contact sheets), `tables.py` (the
palettes and names in `data/<world>.json`). `WorldSource` is the `--source world` frame source.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from vlmvac.config import DEFAULT_ROBOT
from vlmvac.registry import Registry
from vlmvac.sources.base import DayFrames
from vlmvac.sources.world.home import Home, rare_categories
from vlmvac.sources.world.large.world import LARGE
from vlmvac.sources.world.mosaic import save_mosaic
from vlmvac.sources.world.paper.floors import ROOMS
from vlmvac.sources.world.paper.items import ACTION, CATEGORIES
from vlmvac.sources.world.paper.world import PAPER, ROOM_ITEMS
from vlmvac.sources.world.schedule import (
    day_counts,
    day_plan,
    frame_rng,
    frames_plan,
    room_categories,
    room_for_day,
    tag_frame_rng,
)
from vlmvac.sources.world.spec import World
from vlmvac.types import Frame, Label

WORLDS: Registry[World] = Registry("world", paper=PAPER, large=LARGE)
render_frame = PAPER.render  # the paper world's frames, which most tests and benches draw

__all__ = [
    "ACTION",
    "CATEGORIES",
    "Home",
    "ROOMS",
    "ROOM_ITEMS",
    "WORLDS",
    "World",
    "WorldSource",
    "day_counts",
    "day_frame",
    "day_plan",
    "home_for",
    "make_day",
    "make_frames",
    "rare_categories",
    "render_frame",
    "room_categories",
    "room_for_day",
    "save_mosaic",
]


def home_for(robot_id: str = DEFAULT_ROBOT, seed: int = 0, world: str = "paper") -> Home:
    """The home of `robot_id` for world seed `seed` in `world` (one of `WORLDS`; in the paper's,
    robot-0's is the paper's own home, seed unchanged)."""
    return WORLDS[world].home(robot_id, seed)


def make_day(
    seed: int,
    day: int,
    frames_per_day: int | None = None,
    image_size: int = 128,
    home: Home | None = None,
) -> list[Frame]:
    """All frames of one operating day (1-based), with ground truth, in schedule order.

    `seed` is the world seed; `home` (default: the paper's) orders the floors and picks the items.
    """
    plan = day_plan(seed, day, frames_per_day, home)
    return [_day_frame(seed, day, i, category, image_size, home) for i, category in enumerate(plan)]


def day_frame(
    seed: int,
    frame_id: str,
    frames_per_day: int | None = None,
    image_size: int = 128,
    home: Home | None = None,
) -> Frame:
    """The frame of `make_day` named `frame_id`, drawn again on its own."""
    m = _DAY_FRAME_ID.fullmatch(frame_id)
    if m is None or int(m["seed"]) != seed:
        raise ValueError(f"{frame_id!r} is not a day frame of world seed {seed}")
    day, index = int(m["day"]), int(m["index"])
    category = day_plan(seed, day, frames_per_day, home)[index]
    return _day_frame(seed, day, index, category, image_size, home)


_DAY_FRAME_ID = re.compile(r"w(?P<seed>\d+)-d(?P<day>\d+)-(?P<index>\d+)")


def _world(home: Home | None) -> World:
    """`home`'s world (no home: the paper's)."""
    return PAPER if home is None else WORLDS[home.world]


def _day_frame(
    seed: int, day: int, index: int, category: str, image_size: int, home: Home | None
) -> Frame:
    room = room_for_day(day, home)
    image, truth = _world(home).render(frame_rng(seed, day, index), room, category, image_size)
    return Frame(f"w{seed}-d{day}-{index:04d}", image, day, room, truth)


def make_frames(
    seed: int,
    room: str,
    n: int,
    image_size: int = 128,
    categories: list[str] | None = None,
    tag: str = "x",
    home: Home | None = None,
) -> list[Frame]:
    """n frames of one room (day 0) in the schedule's proportions or over `categories` equally."""
    world, frames = _world(home), []
    if room not in world.floors:
        raise ValueError(f"unknown room {room!r}; choose from {', '.join(world.floors)}")
    for i, category in enumerate(frames_plan(seed, room, n, categories, tag, home)):
        image, truth = world.render(tag_frame_rng(seed, tag, i), room, category, image_size)
        frames.append(Frame(f"w{seed}-{tag}-{i:04d}", image, 0, room, truth))
    return frames


@dataclass
class WorldSource:
    """The embedded synthetic household: the paper's 9-day room schedule, fully seeded."""

    seed: int = 0
    frames_per_day: int | None = None
    image_size: int = 128
    spec: str = "world"
    has_truth: bool = True
    robot_id: str = "robot-0"  # whose home: robot-0's is the paper's
    world: str = "paper"  # a name in WORLDS
    usage = "world"
    has_homes = True  # takes no path: its frames come from each robot's own home

    @property
    def home(self) -> Home:
        """The robot's home (`home_for`)."""
        return home_for(self.robot_id, self.seed, self.world)

    def load_day(self, day: int) -> DayFrames:
        home = self.home
        return DayFrames(make_day(home.world_seed, day, self.frames_per_day, self.image_size, home))

    def truth(self, frame_id: str) -> Label | None:
        """The ground truth of one of this world's day frames."""
        home = self.home
        frame = day_frame(home.world_seed, frame_id, self.frames_per_day, self.image_size, home)
        return frame.truth

    @classmethod
    def from_arg(
        cls,
        arg: str,
        seed: int,
        frames_per_day: int | None,
        image_size: int,
        robot_id: str = "robot-0",
        world: str = "paper",
    ):
        """`world` takes no argument."""
        return cls(seed, frames_per_day, image_size, robot_id=robot_id, world=world)
