"""The YOLOv8n checkpoint file: a net no trainer wrote, and vlmvac's own entries riding inside
(the familiarity bank and the score calibration; ultralytics ignores extra keys)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from vlmvac.student.calibration import Platt
from vlmvac.student.familiarity import Familiarity

FAMILIARITY_KEY = "vlmvac_familiarity"
CALIBRATION_KEY = "vlmvac_calibration"  # class index -> Platt map of the raw score's logit


def save_unfitted(yolo: Any, path: Path) -> None:
    """Save a network that no trainer wrote, with its args (imgsz) where `load` reads them."""
    ckpt = yolo.ckpt
    # nothing of another checkpoint (an "ema" key would be loaded instead of this model)
    yolo.ckpt = {"train_args": dict(yolo.model.args)}
    try:
        yolo.save(str(path))
    finally:
        yolo.ckpt = ckpt  # an empty ckpt makes the first fit rebuild the net from the seed


def write_extras(
    path: Path | None, familiarity: Familiarity | None, calibration: dict[int, Platt]
) -> None:
    """Store the familiarity bank and the calibration inside the checkpoint, in one write."""
    if path is None:
        return
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    ckpt[FAMILIARITY_KEY] = None if familiarity is None else familiarity.to_dict()
    ckpt[CALIBRATION_KEY] = {int(c): p.to_dict() for c, p in calibration.items()}
    tmp = path.with_suffix(".extras.tmp")
    torch.save(ckpt, tmp)
    os.replace(tmp, path)


def read_extras(path: Path) -> tuple[Familiarity | None, dict[int, Platt]]:
    """The familiarity bank and calibration stored by `fit` (None and {} when there are none)."""
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    ckpt = ckpt if isinstance(ckpt, dict) else {}
    fam = ckpt.get(FAMILIARITY_KEY)
    cal = ckpt.get(CALIBRATION_KEY) or {}
    return (
        Familiarity.from_dict(fam) if fam else None,
        {int(c): Platt.from_dict(d) for c, d in cal.items()},
    )
