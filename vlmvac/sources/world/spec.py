"""What a world is: the `World` record each world registers in `WORLDS` (this package).

A world says how a robot's home is made from its id and the seed, how one frame of a category on
a floor is drawn, and what its items and floors are called: their actions, and the names a VLM
gives them (the simulated teacher reads those from here, never a world's tables by name).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from vlmvac.sources.world.home import Home
from vlmvac.sources.world.render import render_scene
from vlmvac.sources.world.sprites import Sprite
from vlmvac.types import Label


@dataclass(frozen=True)
class World:
    """One synthetic world: its floors and categories, its homes and how it draws a frame."""

    name: str
    floors: tuple[str, ...]
    categories: tuple[str, ...]
    action: Mapping[str, str]  # category -> suck / avoid
    item_names: Mapping[str, tuple[str, ...]]  # category -> how a VLM names it, canonical first
    floor_names: Mapping[str, tuple[str, ...]]
    make_home: Callable[[str, int], Home]  # (robot_id, seed) -> the robot's home
    floor_view: Callable[[np.random.Generator, str, int], np.ndarray]
    drawers: Mapping[str, Callable[[np.random.Generator, int], Sprite]]
    full_frame: frozenset[str]  # categories that fill the frame (no box of their own)
    sizes: Mapping[str, str | None] | None = None  # category -> small / large, where it has one

    def home(self, robot_id: str, seed: int) -> Home:
        """The home of `robot_id` for world seed `seed`."""
        return self.make_home(robot_id, seed)

    def render(
        self, rng: np.random.Generator, room: str, category: str, image_size: int = 128
    ) -> tuple[np.ndarray, Label]:
        """An RGB uint8 (S, S, 3) frame of `category` on floor `room`, and its ground truth."""
        if room not in self.floors:
            raise ValueError(f"unknown floor {room!r}; choose from {', '.join(self.floors)}")
        if category not in self.drawers:
            raise ValueError(f"unknown {self.name}-world category {category!r}")
        size = None if self.sizes is None else self.sizes[category]
        return render_scene(
            rng,
            self.floor_view,
            room,
            category,
            image_size,
            self.drawers,
            self.action,
            self.full_frame,
            size,
        )
