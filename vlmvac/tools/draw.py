"""A frame with a student's detections drawn on it (`vlmvac predict`)."""

from __future__ import annotations

import numpy as np


def draw_detections(image: np.ndarray, dets, threshold: float = 0.0) -> np.ndarray:
    """A copy of an RGB frame with the boxes at or above threshold drawn: avoid red, suck green."""
    import cv2

    from vlmvac.types import CLASS_NAMES, SUCK

    out = np.ascontiguousarray(image.copy())
    for box, score, cls in zip(dets.boxes, dets.scores, dets.classes):
        if score < threshold:
            continue
        colour = (40, 200, 60) if cls == SUCK else (230, 40, 40)
        x0, y0, x1, y1 = (int(round(v)) for v in box)
        cv2.rectangle(out, (x0, y0), (max(x0, x1 - 1), max(y0, y1 - 1)), colour, 1)
        cv2.putText(
            out,
            f"{CLASS_NAMES[cls]} {score:.2f}",
            (x0 + 2, max(9, y0 + 9)),
            cv2.FONT_HERSHEY_PLAIN,
            0.7,
            colour,
            1,
            cv2.LINE_AA,
        )
    return out
