"""A stored student on image files: each file's detections, drawn to PNG beside the verdict."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from vlmvac.types import Detections


class Predicts(Protocol):
    """What predict needs of a student (every `vlmvac.student` student is one)."""

    def predict(self, images: list[np.ndarray]) -> list[Detections]: ...


@dataclass
class Prediction:
    """One image file: the student's detections, or why the file was skipped."""

    path: Path
    detections: Detections | None = None
    error: str = ""


def image_files(path: Path) -> list[Path]:
    """`path` itself, or the image files under the folder `path` in name order."""
    from vlmvac.sources import IMAGE_SUFFIXES

    if not path.is_dir():
        return [path]
    return sorted(p for p in path.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)


def predict_files(
    student: Predicts, paths: list[Path], out_dir: Path, threshold: float = 0.0
) -> Iterator[Prediction]:
    """Run `student` on each file and draw its boxes at or above `threshold` to out_dir/STEM.png
    (StorageFull when the disk is full: no PNG is half-written)."""
    from vlmvac.pool.images import CorruptImageError, decode_image_file
    from vlmvac.storage import space_checked
    from vlmvac.tools.draw import draw_detections
    from vlmvac.tools.export import write_png

    out_dir.mkdir(parents=True, exist_ok=True)
    for path in paths:
        try:
            image = decode_image_file(path)
        except CorruptImageError as e:
            yield Prediction(path, error=str(e))
            continue
        dets = student.predict([image])[0]
        drawn = draw_detections(image, dets, threshold)
        target = out_dir / f"{path.stem}.png"
        with space_checked(target):  # a full disk stops here, the PNGs drawn so far whole
            write_png(target, drawn)
        yield Prediction(path, dets)
