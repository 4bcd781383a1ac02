"""Turn a parsed answer and grounded boxes into a training Label (the paper's labelling rule)."""

from __future__ import annotations

import numpy as np

from vlmvac.teacher.parse import ParsedAnswer
from vlmvac.types import AVOID, SUCK, Label, full_frame_box


def to_label(
    parsed: ParsedAnswer,
    boxes: np.ndarray | None,
    image_hw: tuple[int, int],
    scores: np.ndarray | None = None,
) -> Label:
    """avoid: top-N grounded boxes (N = count, at least 1) as AVOID; suck: ONE full-frame box.

    Boxes are clipped to the image and empty ones dropped; without `scores` they are taken to be
    sorted best first already.
    """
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
    b = np.zeros((0, 4), np.float32) if boxes is None else np.asarray(boxes, np.float32)
    b = b.reshape(-1, 4)
    if scores is not None:
        s = np.asarray(scores, np.float32).reshape(-1)
        if len(s) != len(b):
            raise ValueError(f"{len(b)} boxes but {len(s)} scores")
        b = b[np.argsort(-s, kind="stable")]
    b = np.clip(b, 0, np.array([w, h, w, h], np.float32))
    b = b[(b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1])][: max(parsed.count, 1)]
    return Label(
        parsed.item,
        "avoid",
        parsed.count,
        parsed.floor,
        b.astype(np.float32),
        np.full(len(b), AVOID, np.int64),
    )
