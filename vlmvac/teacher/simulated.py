"""A simulated VLM and grounder that answer from a world frame's ground truth, with a real VLM's
wording variety and occasional mistakes; deterministic per (seed, frame_id)."""

from __future__ import annotations

import hashlib
import random

import numpy as np

from vlmvac.teacher.base import TeacherReply
from vlmvac.teacher.parse import NONE_ITEM, normalise_item
from vlmvac.teacher.prompt import PROMPT_VERSION
from vlmvac.types import AVOID, Frame, Label, empty_boxes

# Canonical world names → the ways a VLM names them (the canonical name first).
ITEM_SYNONYMS: dict[str, tuple[str, ...]] = {
    "crumbs": ("crumbs", "food crumbs", "bread crumbs", "crumb"),
    "sprinkles": ("sprinkles", "candy sprinkles", "colorful sprinkles"),
    "NONE": ("NONE", "nothing", "none"),
    "pet feces": ("pet feces", "dog poop", "pet waste"),
    "ring": ("ring", "gold ring", "metal ring"),
    "chair leg": ("chair leg", "table leg", "furniture leg"),
    "socks": ("socks", "sock"),
    "puzzle piece": ("puzzle piece", "jigsaw piece", "puzzle pieces"),
    "paperclip": ("paperclip", "paper clip", "paper clips"),
    "USB drive": ("USB drive", "flash drive", "usb stick"),
    "nails": ("nails", "screws", "nail"),
    "lego": ("lego", "lego brick", "toy brick"),
}
FLOOR_SYNONYMS: dict[str, tuple[str, ...]] = {
    "gray carpet": ("gray carpet", "grey carpet", "gray rug"),
    "wooden floor": ("wooden floor", "hardwood", "wood floor"),
    "zigzag carpet": ("zigzag carpet", "blue and orange chevron carpet", "patterned carpet"),
}
ITEM_ACTION = {
    c: ("suck" if c in ("crumbs", "sprinkles", "NONE") else "avoid") for c in ITEM_SYNONYMS
}
_CANONICAL = {normalise_item(s): c for c, names in ITEM_SYNONYMS.items() for s in names}
_NUMBER_WORDS = ("zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine")
_GARBAGE = (
    "I'm sorry, I can't determine what is on the floor in this image.",
    "The floor appears to be {floor} with {item} on it.",
    "{item} {action} {count} {floor}",
    "{item}, {count}, {floor}",
    "Item: {item}\nThe robot should probably be careful here.",
)


def canonical_item(name: str) -> str | None:
    """The world's canonical item for a name a VLM used (a synonym), or None when unknown."""
    key = normalise_item(name)
    if key in _CANONICAL:
        return _CANONICAL[key]
    return _CANONICAL.get(key[:-1]) if key.endswith("s") else _CANONICAL.get(key + "s")


def canonical_floor(description: str) -> str | None:
    """The world's floor for a description a VLM used, or None when unknown."""
    key = description.strip().lower()
    return next((f for f, names in FLOOR_SYNONYMS.items() if key in names), None)


def _rng(seed: int, *parts: str) -> random.Random:
    digest = hashlib.sha256("\x1f".join([str(seed), *parts]).encode()).digest()
    return random.Random(int.from_bytes(digest[:8], "little"))


def _truth(frame: Frame, who: str) -> Label:
    if frame.truth is None:
        raise ValueError(
            f"{who} needs world frames with ground truth; frame {frame.frame_id!r} has none "
            "(use the openai teacher / owlvit grounder for real frames)"
        )
    return frame.truth


def _styled(rng: random.Random, item: str, action: str, count: int, floor: str) -> str:
    """The answer line, sometimes formatted sloppily in the ways real models do (all parseable)."""
    style = rng.random()
    if style < 0.6:
        return f"{item}, {action}, {count}, {floor}"
    variants = (
        lambda: f"{item[:1].upper()}{item[1:]}, {action}, {count}, {floor}.",
        lambda: f"{item}, {action}, {count} item{'s' if count != 1 else ''}, {floor}",
        lambda: f"{item}, {action}, {_NUMBER_WORDS[count] if count < 10 else count}, {floor}",
        lambda: f"```\n{item}, {action}, {count}, {floor}\n```",
        lambda: f"Answer: {item}, {action}, {count}, {floor}",
        lambda: f"{item}, {action.upper()}, {count}, {floor}",
        lambda: f"  {item} ,  {action} , {count} , {floor}  ",
        lambda: f'"{item}, {action}, {count}, {floor}"',
        lambda: f"Sure! Here it is: {item}, {action}, {count}, {floor}.",
    )
    return rng.choice(variants)()


class SimulatedVLM:
    """Answers like a VLM from `frame.truth`; wrong with p=error_rate, unparseable with p/5."""

    name = "simulated"
    model = "simulated-vlm"
    prompt_version = PROMPT_VERSION

    def __init__(self, seed: int = 0, error_rate: float = 0.03):
        if not 0.0 <= error_rate <= 0.8:
            raise ValueError(f"error_rate must be in [0, 0.8], got {error_rate}")
        self.seed = seed
        self.error_rate = error_rate

    def __repr__(self) -> str:
        return f"SimulatedVLM(seed={self.seed}, error_rate={self.error_rate})"

    def ask(self, frame: Frame) -> TeacherReply:
        """One answer line for a world frame."""
        return TeacherReply(
            self.answer(frame), 0.0, model=self.model, prompt_version=self.prompt_version
        )

    def answer(self, frame: Frame) -> str:
        """The raw text this simulated VLM sends for `frame`."""
        truth = _truth(frame, "the simulated teacher")
        rng = _rng(self.seed, "vlm", frame.frame_id)
        item, action, count = truth.item, truth.action, max(int(truth.count), 1)
        floor = truth.floor
        u = rng.random()
        if u < self.error_rate / 5:
            template = rng.choice(_GARBAGE)
            return template.format(item=item, action=action, count=count, floor=floor)
        if u < self.error_rate / 5 + self.error_rate:
            if action == "avoid" and rng.random() < 0.5:
                count = count + 1 if count == 1 or rng.random() < 0.5 else count - 1
            else:
                item = rng.choice([c for c in ITEM_SYNONYMS if c != item])
                action = ITEM_ACTION[item]
        said_item = rng.choice(ITEM_SYNONYMS.get(item, (item,)))
        said_floor = rng.choice(FLOOR_SYNONYMS.get(floor, (floor,)))
        return _styled(rng, said_item, action, count, said_floor)


class SimulatedGrounder:
    """Grounds from `frame.truth`: jittered truth boxes when the item is right, junk when wrong."""

    name = "simulated"

    def __init__(self, seed: int = 0, jitter: float = 0.05):
        self.seed = seed
        self.jitter = jitter

    def __repr__(self) -> str:
        return f"SimulatedGrounder(seed={self.seed}, jitter={self.jitter})"

    def ground(self, frame: Frame, item: str, count: int) -> tuple[np.ndarray, np.ndarray]:
        """Top-max(count, 1) boxes (float32 pixel xyxy) and scores, best first."""
        truth = _truth(frame, "the simulated grounder")
        if normalise_item(item) == NONE_ITEM:
            return empty_boxes(), np.zeros((0,), np.float32)
        rng = np.random.default_rng(_rng(self.seed, "ground", frame.frame_id, item).getrandbits(64))
        h, w = frame.image.shape[:2]
        n = max(int(count), 1)
        right = canonical_item(item) == truth.item and truth.action == "avoid"
        found = truth.boxes[truth.classes == AVOID] if right else empty_boxes()
        if not right and rng.random() < 0.5:
            return empty_boxes(), np.zeros((0,), np.float32)
        size = np.concatenate([found[:, 2:] - found[:, :2]] * 2, axis=1)
        boxes = found + rng.normal(0.0, self.jitter, found.shape) * size
        scores = rng.uniform(0.3, 0.9, len(found))
        # A real grounder always has lower-scored spurious boxes that fill a too-large count.
        k = 2 if right else n
        wh = rng.uniform(0.1, 0.3, (k, 2)) * (w, h)
        xy = rng.uniform(0, 1, (k, 2)) * ((w, h) - wh)
        boxes = np.concatenate([boxes, np.concatenate([xy, xy + wh], axis=1)])
        scores = np.concatenate([scores, rng.uniform(0.05, 0.25, k)])
        boxes = np.clip(boxes, 0, [w, h, w, h])
        order = np.argsort(-scores, kind="stable")[:n]
        return boxes[order].astype(np.float32), scores[order].astype(np.float32)
