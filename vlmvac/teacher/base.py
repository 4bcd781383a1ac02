"""The teacher's interfaces: a VLM answering one line per frame, a grounder boxing items."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from vlmvac.types import Frame


@dataclass
class TeacherReply:
    """A VLM's raw one-line answer for one frame, with what it cost."""

    raw: str
    latency_s: float
    prompt_tokens: int = 0
    completion_tokens: int = 0
    cached: bool = False
    model: str = ""
    prompt_version: str = ""


class TeacherError(Exception):
    """The teacher could not be asked (transport failure, bad configuration)."""


class TeacherTimeout(TeacherError):
    """Every attempt timed out."""


class TeacherRateLimited(TeacherError):
    """The service kept answering 429 until the retries ran out."""


class TeacherFailed(TeacherError):
    """Any other failure: a non-retryable status, a server error that persisted, no connection."""


class GrounderError(Exception):
    """The grounder could not be loaded or run."""


@runtime_checkable
class Teacher(Protocol):
    """A VLM asked about one frame at a time; raises `TeacherError` on transport failure."""

    name: str

    def ask(self, frame: Frame) -> TeacherReply: ...


@runtime_checkable
class Grounder(Protocol):
    """An open-vocabulary detector: boxes (N, 4) float32 pixel xyxy and scores (N,), best first."""

    def ground(self, frame: Frame, item: str, count: int) -> tuple[np.ndarray, np.ndarray]: ...
