"""The YOLOv8n student's base: trained on the pretraining world, then given a fresh 2-class head."""

from __future__ import annotations

import tempfile
from pathlib import Path

from vlmvac.metrics.detection import evaluate
from vlmvac.metrics.energy import EnergyMeter
from vlmvac.student.pretrain import BaseRecipe, PretrainSpec
from vlmvac.student.yolo import YoloStudent
from vlmvac.tools.export import export_yolo

# Bump when this recipe changes: it is part of the base's cache key.
YOLO_PRETRAIN_VERSION = 2
HELDOUT_FRAMES = 300  # pretraining frames after the training ones, scored once the base is built


def pretrain_args(batch: int) -> dict:
    """The train() arguments of the base's pretraining (docs/real-teachers.md has the measurements).

    From random init in a dozen epochs, ultralytics' defaults (3 warm-up epochs, a step per 64
    images, mosaic, its automatic AdamW at lr 7e-4) leave YOLOv8n finding almost nothing.
    """
    return {"optimizer": "AdamW", "lr0": 0.004, "warmup_epochs": 0.0, "nbs": batch, "mosaic": 0.0}


def pretrain_yolo(spec: PretrainSpec, out: Path, progress: bool = False) -> dict:
    """Train YOLOv8n from yolov8n.yaml to find the pretraining world's objects (one class, as the
    built-in base's heatmap), score it on held-out frames, then give it a new 2-class head and
    save it to `out` (the COCO weights' analogue); returns its cost and held-out score."""
    # the pretraining world loads only when a base is built, not with every `vlmvac.student`
    from vlmvac.sources.world.pretrain import make_pretrain_frames

    frames = make_pretrain_frames(spec.seed, spec.frames + HELDOUT_FRAMES, spec.image_size)
    frames, held = frames[: spec.frames], frames[spec.frames :]
    labels = [f.label() for f in frames]
    # pretraining is from random init by design: no warning about it
    student = YoloStudent(
        image_size=spec.image_size, batch_size=spec.batch_size, warn_random_init=False
    )
    with tempfile.TemporaryDirectory(prefix="vlmvac-yolo-pretrain-") as tmp:
        data = export_yolo([f.image for f in frames], labels, Path(tmp) / "data", names=("object",))
        batch = min(spec.batch_size, len(frames))
        with EnergyMeter() as meter:
            stats = student.train_on(
                data, len(frames), spec.epochs, None, spec.seed, progress, pretrain_args(batch)
            )
    k = max(1, len(frames) // 5)
    student.calibrate([f.image for f in frames[:k]], labels[:k])
    score = evaluate(student.predict([f.image for f in held]), [f.label() for f in held])
    student.model = student._fresh_head(student.model, seed=spec.seed)
    student.save(out)
    heldout = {"frames": len(held), "conf": 0.9, "precision": score.precision}
    heldout.update(recall=score.recall, f1=score.f1)
    return {**stats.cost(spec.frames, meter), "heldout": heldout}


def _key_fields() -> dict:
    from importlib.metadata import version

    return {
        "student": "yolov8n",
        "recipe": YOLO_PRETRAIN_VERSION,
        "ultralytics": version("ultralytics"),
    }


YOLO_RECIPE = BaseRecipe("yolov8n", "yolov8n-base", pretrain_yolo, key_fields=_key_fields)
