"""The YOLOv8n student's base: trained on the pretraining world, then given a fresh 2-class head."""

from __future__ import annotations

import tempfile
from pathlib import Path

from vlmvac.metrics.energy import EnergyMeter
from vlmvac.student.pretrain import BaseRecipe, PretrainSpec
from vlmvac.student.yolo import YoloStudent
from vlmvac.tools.export import export_yolo

# Bump when this recipe changes: it is part of the base's cache key.
YOLO_PRETRAIN_VERSION = 1


def pretrain_yolo(spec: PretrainSpec, out: Path, progress: bool = False) -> dict:
    """Train YOLOv8n from yolov8n.yaml on the pretraining world's categories, then give it a new
    2-class head and save it to `out` (the COCO weights' analogue); returns its cost."""
    # the pretraining world loads only when a base is built, not with every `vlmvac.student`
    from vlmvac.sources.world.pretrain import PRETRAIN_CATEGORIES, make_pretrain_frames

    frames = make_pretrain_frames(spec.seed, spec.frames, spec.image_size)
    labels = [f.label(by_category=True) for f in frames]
    # pretraining is from random init by design: no warning about it
    student = YoloStudent(
        image_size=spec.image_size, batch_size=spec.batch_size, warn_random_init=False
    )
    with tempfile.TemporaryDirectory(prefix="vlmvac-yolo-pretrain-") as tmp:
        data = export_yolo(
            [f.image for f in frames], labels, Path(tmp) / "data", names=PRETRAIN_CATEGORIES
        )
        with EnergyMeter() as meter:
            stats = student.train_on(data, len(frames), spec.epochs, None, spec.seed, progress)
    student.model = student._fresh_head(student.model, seed=spec.seed)
    student.save(out)
    return stats.cost(spec.frames, meter)


def _key_fields() -> dict:
    from importlib.metadata import version

    return {
        "student": "yolov8n",
        "recipe": YOLO_PRETRAIN_VERSION,
        "ultralytics": version("ultralytics"),
    }


YOLO_RECIPE = BaseRecipe("yolov8n", "yolov8n-base", pretrain_yolo, key_fields=_key_fields)
