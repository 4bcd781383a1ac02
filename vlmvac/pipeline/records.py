"""What each step of an operating day hands on to the next (see `vlmvac.pipeline.day`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from vlmvac.types import Detections, Frame, Label

if TYPE_CHECKING:
    from vlmvac.student.base import Student


@dataclass
class Ingested:
    """The day's frames and the content hashes under which their images are stored."""

    frames: list[Frame]
    shas: list[str]
    has_truth: bool
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (frame name, why unreadable)


@dataclass
class Gated:
    """The student's detections (before tonight's training) and which frames go to the teacher."""

    detections: list[Detections]
    scores: np.ndarray
    queried: np.ndarray  # bool mask over the day's frames
    audited: np.ndarray  # confident frames also asked, only to score the student vs the teacher
    conf: np.ndarray | None = None  # each frame's top confidence alone
    ood: np.ndarray | None = None  # each frame's familiarity factor (1: none)
    student: Student | None = None  # the one that gated: yesterday's, tonight's starting point


@dataclass
class Counts:
    """What happened to the day's frames at the gate and the teacher."""

    audits: int
    frames: int
    skipped: int
    queries: int
    deferred: int
    parse_errors: int
    failed: int
    ungrounded: int = 0  # avoid answers with no usable box: asked, answered, never trained on


@dataclass
class Scores:
    """F1 of the student that gated the day, vs the truth and vs the teacher (None: no data)."""

    f1: float | None = None
    precision: float | None = None
    recall: float | None = None
    f1_teacher: float | None = None
    precision_teacher: float | None = None
    recall_teacher: float | None = None
    f1_paper: float | None = None
    precision_paper: float | None = None
    recall_paper: float | None = None


@dataclass
class Buffer:
    """Tonight's training set: frames with the teacher's labels."""

    frame_ids: list[str]
    shas: list[str]
    labels: list[Label]
    clusters: np.ndarray | None = None
    source_days: np.ndarray = field(default_factory=lambda: np.zeros((0,), np.int64))


@dataclass
class Trained:
    """What tonight's fine-tuning cost, where the new student is stored, and the student."""

    checkpoint: str
    samples: int
    steps: int
    sample_steps: int
    seconds: float
    energy_j: float
    energy_source: str
    student: Student | None = None
    threads: int = 1  # torch threads the fit ran on
