"""What every frame source is: the protocol, a day's frames and the errors a source raises."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from vlmvac.errors import ClearError
from vlmvac.types import Frame


class FrameSourceError(ValueError):
    """A frame source that cannot give frames: a bad spec, or a missing, empty or odd path."""


class NoFramesDecoded(ClearError, RuntimeError):
    """A day whose frame files were all skipped (a mount not ready?): the day is not done."""


@dataclass
class DayFrames:
    """The readable frames of a day and the (name, reason) of every frame that was skipped."""

    frames: list[Frame]
    skipped: list[tuple[str, str]] = field(default_factory=list)


class FrameSource(Protocol):
    """Yields the frames of one operating day.

    A source whose frames carry ground truth (`has_truth`) also has `truth(frame_id)`.
    """

    spec: str
    has_truth: bool

    def load_day(self, day: int) -> DayFrames: ...
