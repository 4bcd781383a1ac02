"""What a replay strategy reads of each stored answer besides its row: the features it clusters
and the gating student's uncertainty on the answer's frame."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from vlmvac.pipeline.backends import Backends
    from vlmvac.student.base import Student


def uncertainty(images: Any, found: list[dict], student: Student | None) -> np.ndarray:
    """1 - the gating student's top confidence on each row's frame (1: no student yet)."""
    if student is None or not found:
        return np.ones(len(found), np.float32)
    dets = student.predict([images.get(r["image_sha"]) for r in found])
    return 1.0 - np.asarray([d.max_score for d in dets], np.float32)


def clustered(
    backends: Backends, kind: str | None, found: list[dict], student: Student | None
) -> np.ndarray:
    """What a clustering strategy clusters: answer embeddings or image features of each row."""
    if kind == "language" and found:
        return np.asarray([r["embedding"] for r in found], np.float32)
    if kind == "image" and found:
        images = backends.pool.images
        extractor = backends.image_features(student)
        return extractor.extract([images.get(r["image_sha"]) for r in found])
    return np.zeros((len(found), 0), np.float32)
