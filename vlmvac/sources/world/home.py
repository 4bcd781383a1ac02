"""A robot's home: the world seed its frames are drawn from, its floors and the items of each room.

Every world makes its homes from the robot's id and the seed: the paper's in `paper/world.py`
(robot-0 lives in the paper's own home), the large world's in `large/world.py`; `home_for` in
this package picks the world.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Home:
    """One robot's world: the seed its frames are drawn from, its floors in visiting order, and
    the room-specific categories of each floor."""

    robot_id: str
    world_seed: int
    floors: tuple[str, ...]
    items: tuple[tuple[str, tuple[str, ...]], ...]  # (room, its specific categories), hashable
    common: tuple[str, ...]  # the categories of every room
    frames: tuple[int, int, int]  # a day's frames per common and per specific category, spread
    world: str = "paper"
    visits: tuple[str, ...] = ()  # the room of each day, repeated; empty: `floors` in turn

    def room_for_day(self, day: int) -> str:
        """The room visited on (1-based) day `day`: the floors in this home's order, repeated
        (or the day's room of `visits`)."""
        if day < 1:
            raise ValueError(f"days are 1-based, got {day}")
        if self.visits:
            return self.visits[(day - 1) % len(self.visits)]
        return self.floors[(day - 1) % len(self.floors)]

    def room_items(self, room: str) -> tuple[str, ...]:
        """The room's specific categories (4 in the paper's world)."""
        return dict(self.items)[room]


def rare_categories(home: Home, max_rooms: int = 2) -> frozenset[str]:
    """The home's specific categories found in at most `max_rooms` of its rooms (never common)."""
    rooms: dict[str, int] = {}
    for _room, categories in home.items:
        for c in set(categories):
            rooms[c] = rooms.get(c, 0) + 1
    return frozenset(c for c, n in rooms.items() if n <= max_rooms and c not in home.common)
