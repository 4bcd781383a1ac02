"""The student interface: what the day needs from a detector it gates with and trains nightly."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from vlmvac.types import Detections, Label

if TYPE_CHECKING:
    from vlmvac.config import RunConfig
    from vlmvac.student.train import TrainStats


class Student(Protocol):
    """A detector of avoid items and suck frames, fine-tuned each night.

    `from_config` makes the base student a run starts from (on its pretrained `base`, None:
    none); `load` reads what `save` wrote. A student may also have `detect(images) ->
    (detections, familiarity)` for the gate, `config_problem(cfg) -> (field, why) | None` for
    settings it cannot run with, `follow_run(cfg)` to take the run's training settings once
    loaded from a checkpoint, and `takes_weights = True` when `--student-weights` replaces its
    pretrained base. How its pretrained base is made is a `BaseRecipe` in `BASES`.
    """

    image_size: int

    def predict(self, images: Sequence[np.ndarray]) -> list[Detections]: ...

    def fit(
        self,
        images: Sequence[np.ndarray],
        labels: list[Label],
        epochs: int,
        max_seconds: float | None = None,
        seed: int = 0,
        progress: bool = False,
    ) -> TrainStats: ...

    def save(self, path: str | Path) -> None: ...

    @classmethod
    def load(cls, path: str | Path, **opts: Any) -> Student: ...

    @classmethod
    def from_config(cls, cfg: RunConfig, base: Path | None = None) -> Student: ...
