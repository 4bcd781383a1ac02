"""The pretraining world's frames: other objects on other floors, the COCO to the rooms' household.

It shares no floor and no item with the evaluation rooms. A detector backbone is pretrained here to
find these objects in their own categories, then gets a fresh suck/avoid head for the rooms.
Frames are drawn with the evaluation world's primitives (canvas sprites, placement, shadows,
lighting, camera), so only the content differs, not the rendering.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vlmvac.sources.world.camera import camera, camera_params, lighting
from vlmvac.sources.world.mosaic import save_mosaic
from vlmvac.sources.world.pretrain.floors import PRETRAIN_FLOORS, pretrain_floor_view
from vlmvac.sources.world.pretrain.items import PRETRAIN_CATEGORIES, PRETRAIN_DRAWERS
from vlmvac.sources.world.render import composite, draw_one
from vlmvac.sources.world.sprites import Sprite
from vlmvac.types import AVOID, Frame, Label

# Stream keys after the schedule's 0-3 (day frame/plan, tag frame/plan): never the same seeds.
_FRAME, _PLAN = 4, 5
_CAT_KEY, _FLOOR_KEY = 0, 1
# Share of the 2nd and 3rd instances drawn from another category, so one frame can mix classes.
_MIX = 0.25
_SLOTS = (*PRETRAIN_CATEGORIES, None)  # None: an empty floor, as common as one category


@dataclass
class PretrainFrame:
    """One pretraining frame: RGB uint8 image, pixel xyxy boxes, category indices, floor name."""

    image: np.ndarray
    boxes: np.ndarray
    classes: np.ndarray
    floor: str

    def label(self) -> Label:
        """The training label: "object"/avoid with every box (class AVOID), or NONE/suck on an
        empty floor."""
        n = len(self.boxes)
        return Label(
            "object" if n else "NONE", "avoid" if n else "suck", n, self.floor, self.boxes,
            np.full(n, AVOID, np.int64),
        )  # fmt: skip

    def as_frame(self, frame_id: str) -> Frame:
        """The frame as a world `Frame` (item = its categories, all boxes AVOID), for mosaics."""
        names = dict.fromkeys(PRETRAIN_CATEGORIES[int(c)] for c in self.classes)
        item = "+".join(names) or "empty"
        label = Label(
            item, "avoid", len(self.boxes), self.floor, self.boxes, np.full(len(self.boxes), AVOID)
        )
        return Frame(frame_id, self.image, 0, self.floor, label)


def pretrain_frame_rng(seed: int, index: int) -> np.random.Generator:
    """The generator that draws pretraining frame `index`."""
    return np.random.default_rng(np.random.SeedSequence([seed, _FRAME, index]))


def _cycled(seed: int, key: int, index: int, k: int) -> int:
    """Slot of frame `index` in shuffled blocks of k: every k frames in a row hold each slot once."""
    block, pos = divmod(index, k)
    rng = np.random.default_rng(np.random.SeedSequence([seed, _PLAN, key, block]))
    return int(rng.permutation(k)[pos])


def render_pretrain_frame(
    rng: np.random.Generator, floor: str, category: str | None, image_size: int = 128
) -> PretrainFrame:
    """A frame of 1-3 objects, mostly of `category` (None: empty), on a pretraining floor."""
    if category is not None and category not in PRETRAIN_DRAWERS:
        raise ValueError(f"unknown pretraining category {category!r}")
    s = int(image_size)
    # Floor, light and camera first, as in render_frame: same rng state, same bare scene.
    img = pretrain_floor_view(rng, floor, s)
    light = lighting(rng, s)
    cam = camera_params(rng, s)
    sprites: list[Sprite] = []
    boxes: list[np.ndarray] = []
    classes: list[int] = []
    if category is not None:
        for k in range(int(rng.integers(1, 4))):
            cat = category
            if k > 0 and rng.random() < _MIX:
                cat = PRETRAIN_CATEGORIES[int(rng.integers(len(PRETRAIN_CATEGORIES)))]
            got = draw_one(rng, cat, s, boxes, PRETRAIN_DRAWERS, frozenset())
            if got is not None:
                sprites.append(got[0])
                boxes.append(got[1])
                classes.append(PRETRAIN_CATEGORIES.index(cat))
    composite(rng, img, sprites, flat=False)
    img *= light
    box_arr = np.clip(np.stack(boxes), 0, s) if boxes else np.zeros((0, 4))
    return PretrainFrame(
        camera(cam, img), box_arr.astype(np.float32), np.array(classes, np.int64), floor
    )


def make_pretrain_frames(seed: int, n: int, image_size: int = 128) -> list[PretrainFrame]:
    """n pretraining frames; frame i depends only on (seed, i), categories and floors cycle evenly.

    Each block of len(PRETRAIN_CATEGORIES) + 1 frames holds every category once plus one empty
    floor, in shuffled order; each block of len(PRETRAIN_FLOORS) frames holds every floor once.
    """
    frames = []
    for i in range(n):
        category = _SLOTS[_cycled(seed, _CAT_KEY, i, len(_SLOTS))]
        floor = PRETRAIN_FLOORS[_cycled(seed, _FLOOR_KEY, i, len(PRETRAIN_FLOORS))]
        frames.append(
            render_pretrain_frame(pretrain_frame_rng(seed, i), floor, category, image_size)
        )
    return frames


def save_pretrain_mosaic(frames: list[PretrainFrame], path, cols: int = 8) -> Path:
    """Write pretraining frames as a captioned PNG grid with their boxes; returns the path."""
    return save_mosaic([f.as_frame(f"p{i:04d}") for i, f in enumerate(frames)], path, cols)
