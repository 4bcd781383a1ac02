"""Turn a parsed answer and grounded boxes into a training Label (the paper's labelling rule).

One rule for every grounder: an avoid label keeps the grounded boxes scored at or above the
grounding threshold, best first, at most `count`; a box under it never becomes a label. With
none left the answer is `no_box` (counted, never trained on). A grounder whose boxes carry no
score (the VLM grounder: the model asserts each box it gives) scores each 1.0, so its boxes pass.
"""

from __future__ import annotations

import numpy as np

from vlmvac.teacher.parse import ParsedAnswer
from vlmvac.types import AVOID, SUCK, Label, full_frame_box

# OWL-ViT's own detection threshold: the value its authors' demo and the Hugging Face
# `post_process_object_detection` example use for text-queried detection (docs/teacher.md).
GROUND_THRESHOLD = 0.1


def keep_boxes(
    boxes: np.ndarray | None,
    scores: np.ndarray | None,
    image_hw: tuple[int, int],
    count: int,
    threshold: float = GROUND_THRESHOLD,
) -> tuple[np.ndarray, np.ndarray]:
    """(boxes, scores) that become a label: clipped, non-empty, score >= threshold, best first,
    at most max(count, 1); boxes without scores score 1.0."""
    h, w = int(image_hw[0]), int(image_hw[1])
    b = np.zeros((0, 4), np.float32) if boxes is None else np.asarray(boxes, np.float32)
    b = b.reshape(-1, 4)
    s = np.ones(len(b), np.float32) if scores is None else np.asarray(scores, np.float32)
    s = s.reshape(-1)
    if len(s) != len(b):
        raise ValueError(f"{len(b)} boxes but {len(s)} scores")
    order = np.argsort(-s, kind="stable")
    b, s = np.clip(b[order], 0, np.array([w, h, w, h], np.float32)), s[order]
    ok = (b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1]) & (s >= threshold)
    n = max(int(count), 1)
    return b[ok][:n].astype(np.float32), s[ok][:n].astype(np.float32)


def to_label(
    parsed: ParsedAnswer,
    boxes: np.ndarray | None,
    image_hw: tuple[int, int],
    scores: np.ndarray | None = None,
    threshold: float = GROUND_THRESHOLD,
) -> Label:
    """avoid: the grounded boxes `keep_boxes` keeps, as AVOID; suck: ONE full-frame box."""
    h, w = int(image_hw[0]), int(image_hw[1])
    if parsed.action == "suck":
        return Label(
            parsed.item,
            "suck",
            parsed.count,
            parsed.floor,
            full_frame_box(h, w),
            np.array([SUCK], np.int64),
        )
    if parsed.action != "avoid":
        raise ValueError(f"action must be 'avoid' or 'suck', got {parsed.action!r}")
    b, _ = keep_boxes(boxes, scores, image_hw, parsed.count, threshold)
    return Label(
        parsed.item,
        "avoid",
        parsed.count,
        parsed.floor,
        b,
        np.full(len(b), AVOID, np.int64),
    )
