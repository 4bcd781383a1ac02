"""Ultralytics training arguments for one night's fine-tune of the YOLOv8n student, by recipe.

Ultralytics' defaults are tuned for 100+ epochs on COCO. In ultralytics 8.4 a short night meets
them like this (engine/trainer.py):

- warm-up lasts `min(warmup_epochs, epochs - 1)` epochs (3 by default): in a 3-epoch night the
  first 2 epochs ramp the learning rate up from 0 and the bias rate down from 0.1;
- gradients accumulate to a nominal batch `nbs` of 64: at batch 16 the optimiser steps once per
  4 batches, about 5 times an epoch of 300 frames;
- mosaic closes for the last `close_mosaic` (10) epochs, so a night shorter than that trains
  without mosaic anyway; in a longer night, each mosaic tile halves every item of a small frame.

Each recipe is a set of documented `model.train` arguments (no patched internals). Which one a
run uses is `--yolo-recipe`; the study that chooses between them is in docs/results.md.
"""

from __future__ import annotations

from collections.abc import Callable

# recipe name -> the train() arguments it sets, given the night's batch size
RECIPES: dict[str, Callable[[int], dict]] = {
    # no warm-up, one optimiser step per batch, no mosaic (the default, by the study)
    "nightly": lambda batch: {"warmup_epochs": 0.0, "nbs": batch, "mosaic": 0.0},
    # ultralytics' own defaults
    "ultralytics": lambda batch: {},
    # the same with the backbone (yolov8n.yaml's layers 0-9) frozen: half the backward pass,
    # and the base's features kept
    "nightly-frozen": lambda batch: {
        "warmup_epochs": 0.0,
        "nbs": batch,
        "mosaic": 0.0,
        "freeze": 10,
    },
}


def recipe_overrides(name: str, batch: int) -> dict:
    """The ultralytics train() arguments of recipe `name` for a night at `batch` images a step."""
    if name not in RECIPES:
        raise ValueError(f"unknown YOLO recipe {name!r}; choose from {', '.join(RECIPES)}")
    return RECIPES[name](batch)
