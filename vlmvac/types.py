"""Plain data types shared by every stage: frames, labels, detections."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

AVOID, SUCK = 0, 1
CLASS_NAMES = ("avoid", "suck")
ACTIONS = {"avoid": AVOID, "suck": SUCK}


def empty_boxes() -> np.ndarray:
    """A (0, 4) float32 box array."""
    return np.zeros((0, 4), np.float32)


@dataclass
class Label:
    """What is on the floor of one frame: the paper's (item, action, count, floor) plus boxes.

    Boxes are pixel xyxy in the frame; classes are AVOID/SUCK. Following the paper, an avoid frame
    carries one box per grounded item and a suck frame carries ONE full-frame suck box.
    """

    item: str
    action: str
    count: int
    floor: str
    boxes: np.ndarray = field(default_factory=empty_boxes)
    classes: np.ndarray = field(default_factory=lambda: np.zeros((0,), np.int64))
    # The item's size class in the large world (small/large; None: the paper's world, or NONE).
    # Out of repr: frame digests hash repr(truth), and a paper-world label (size None) must
    # digest by what it shows alone, as the digests pinned in tests/sources/test_homes.py do.
    size: str | None = field(default=None, repr=False)

    def text(self) -> str:
        """The paper's one-line answer format: `item, action, count, floor`."""
        return f"{self.item}, {self.action}, {self.count}, {self.floor}"


@dataclass
class Frame:
    """One camera frame: an RGB uint8 image (H, W, 3) with its id, day and optional ground truth."""

    frame_id: str
    image: np.ndarray
    day: int
    room: str | None = None
    truth: Label | None = None


@dataclass
class Detections:
    """A detector's output for one frame: pixel xyxy boxes, confidences in [0, 1], classes."""

    boxes: np.ndarray
    scores: np.ndarray
    classes: np.ndarray

    @property
    def max_score(self) -> float:
        """The highest confidence of any box, 0.0 when there is none (what the gate looks at)."""
        return float(self.scores.max()) if len(self.scores) else 0.0

    @staticmethod
    def empty() -> Detections:
        return Detections(empty_boxes(), np.zeros((0,), np.float32), np.zeros((0,), np.int64))


def full_frame_box(height: int, width: int) -> np.ndarray:
    """The (1, 4) box that covers the whole view: the paper's label for a suck frame."""
    return np.array([[0.0, 0.0, float(width), float(height)]], np.float32)
