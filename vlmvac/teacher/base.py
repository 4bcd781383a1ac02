"""The teacher's interfaces: a VLM answering one line per frame, a grounder boxing items."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Protocol, runtime_checkable

import numpy as np

from vlmvac.errors import ClearError
from vlmvac.teacher.parse import AnswerParseError
from vlmvac.types import Frame, Label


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


class TeacherError(ClearError):
    """The teacher could not be asked (transport failure, bad configuration)."""


class TeacherTimeout(TeacherError):
    """Every attempt timed out."""


class TeacherRateLimited(TeacherError):
    """The service kept answering 429 until the retries ran out."""


class TeacherWaitTooLong(TeacherRateLimited):
    """The endpoint asked to wait (`Retry-After`) longer than a frame's bound: the day stops."""


class TeacherStopped(TeacherError):
    """The day stopped asking (breaker, a long `Retry-After`) while this frame waited to retry."""


class TeacherFailed(TeacherError):
    """Any other failure: a non-retryable status, a server error that persisted, no connection."""


class TeacherRefused(TeacherFailed):
    """The endpoint refuses every request (401/403: key or permission; 404: unknown model)."""


class TeacherServerError(TeacherFailed):
    """The endpoint kept answering 5xx (or 408/409) until the retries ran out."""


class TeacherUnreachable(TeacherFailed):
    """No connection to the endpoint, after the retries."""


class TeacherBadReply(TeacherFailed):
    """The endpoint answered, but not with a chat completion (empty body, HTML, no message)."""


class TeacherBadRequest(TeacherFailed):
    """This one request was refused (400/413/422, e.g. a bad image); other frames may pass."""


class TeacherUnavailable(TeacherError):
    """Too many of a day's teacher requests failed: the day stops and is not done.

    `transient`: every failure was a timeout, a rate limit or a server error, so trying again
    later may help; otherwise (a bad key, an unknown model, a dead endpoint) it will not.
    """

    def __init__(self, message: str, transient: bool = False):
        super().__init__(message)
        self.transient = transient


class BreakerOpen(TeacherError):
    """Not asked: the circuit breaker had opened after consecutive endpoint failures."""


class DayStopped(TeacherError):
    """Not asked: a `STOP_ERRORS` failure had stopped the day asking."""


class OverBudget(TeacherError):
    """Not asked: over the day's query budget, so deferred to the next day."""


# Failures that say the endpoint, not the frame, is broken: they count towards the breaker.
ENDPOINT_ERRORS = (
    TeacherRefused,
    TeacherUnreachable,
    TeacherServerError,
    TeacherBadReply,
    TeacherTimeout,
    TeacherRateLimited,
)
# Failures after which the day stops asking at once.
STOP_ERRORS = (TeacherWaitTooLong,)
# Failures that may pass when the day is asked again later (not a bad key or a dead URL).
TRANSIENT_ERRORS = (TeacherStopped, TeacherTimeout, TeacherRateLimited, TeacherServerError)
# Frames the day did not ask, for a reason that may pass when it is asked again.
NOT_ASKED = (BreakerOpen, DayStopped, OverBudget)


class Status(str, Enum):
    """What became of one frame's question; a str, stored as its value (`experiences.status`)."""

    OK = "ok"
    PARSE_ERROR = "parse_error"  # the teacher answered, but not in the format asked
    NO_BOX = "no_box"  # an item to avoid, and no usable box for it
    DEFERRED = "deferred"  # over the day's budget: asked another day
    FAILED = "failed"  # not answered (the endpoint, the breaker, a stopped day)

    def __str__(self) -> str:
        return self.value

    @property
    def asked(self) -> bool:
        """Whether the teacher answered: one of the day's queries."""
        return self in (Status.OK, Status.PARSE_ERROR, Status.NO_BOX)


@dataclass
class TeacherResult:
    """What asking the teacher about one frame gave: a label, or why there is none.

    `error`: what the teacher raised (a `TeacherError`, or whatever a broken teacher raised), an
    `AnswerParseError`, a `NoBox`, a `GroundingFailed`, or why the frame was not asked (one of
    `NOT_ASKED`); None when nothing went wrong. `error_text` is what users see of it.
    """

    frame_id: str
    status: Status  # a plain string is taken as its Status
    raw: str = ""
    label: Label | None = None
    error: Exception | None = None
    latency_s: float = 0.0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    cached: bool = False
    model: str = ""
    prompt_version: str = ""

    def __post_init__(self) -> None:
        self.status = Status(self.status)
        if self.error is not None and not isinstance(self.error, Exception):
            raise TypeError(f"error must be an exception or None, got {self.error!r}")

    def failed_with(self, e: Exception) -> TeacherResult:
        """This result marked failed by `e`."""
        self.status, self.error = Status.FAILED, e
        return self

    @property
    def error_text(self) -> str:
        """The text users see of `error` ("" when none): what asking raised after its class
        name; the answer's own errors and the reasons for not asking as they are."""
        e = self.error
        if e is None:
            return ""
        if isinstance(e, (AnswerParseError, NoBox, GroundingFailed, *NOT_ASKED)):
            return str(e)
        return f"{type(e).__name__}: {e}"

    @property
    def transient(self) -> bool:
        """Whether asking again later may help."""
        e = self.error
        if isinstance(e, GroundingFailed):
            return e.transient
        return isinstance(e, (*TRANSIENT_ERRORS, *NOT_ASKED))


def unavailable(results: Sequence[TeacherResult], limit: float, what: str) -> None:
    """Raise TeacherUnavailable when the day stopped asking (the breaker opened, a `Retry-After`
    past the bound) or its failures pass `limit` (--max-teacher-failures: a share below 1).

    Never transient: each request was already retried within its bound, so retrying the step at
    once would only ask a dead endpoint the same again; a later run asks the day again.
    `what` names the day in the message ("RUN day N").
    """
    failed = [r for r in results if r.status is Status.FAILED]
    asked = sum(r.status is not Status.DEFERRED for r in results)
    over = len(failed) > (limit * asked if limit < 1 else limit)
    waits = any(isinstance(r.error, STOP_ERRORS) for r in failed)
    tripped = any(isinstance(r.error, BreakerOpen) for r in failed)
    if not failed or not (over or tripped or waits):
        return
    not_causes = (BreakerOpen, DayStopped, TeacherStopped)
    firsts = [r for r in failed if not isinstance(r.error, not_causes)] or failed[:1]
    why = next((r for r in firsts if isinstance(r.error, STOP_ERRORS)), firsts[0]).error_text
    if waits:
        stop = "the endpoint asked to wait past the bound"
    else:
        stop = "the circuit breaker opened" if tripped else "over --max-teacher-failures"
    again = (
        "run it again later"
        if all(r.transient for r in failed)
        else "fix the teacher and run it again"
    )
    raise TeacherUnavailable(
        f"{what}: the teacher failed on {len(failed)} of {asked} frames ({stop}; first: {why}); "
        f"nothing was written and the day is not done: {again}",
        transient=False,
    )


class GrounderError(Exception):
    """The grounder could not be loaded or run."""


class NoBox(GrounderError):
    """The grounder ran but found no usable box for the item; the message says what it saw."""


class GroundingFailed(GrounderError):
    """The grounder raised on an answered frame; `transient`: whether that failure may pass."""

    def __init__(self, message: str, transient: bool = False):
        super().__init__(message)
        self.transient = transient


class AmbiguousBoxFormat(NoBox):
    """The grounder's answer reads as different boxes in the box formats it could be in (its
    `readings`), and no format was declared: it gives no box rather than a guessed one."""

    def __init__(self, message: str, readings: tuple[str, ...] = ()):
        super().__init__(message)
        self.readings = readings


@runtime_checkable
class Teacher(Protocol):
    """A VLM asked about one frame at a time; raises `TeacherError` on transport failure."""

    name: str

    def ask(self, frame: Frame) -> TeacherReply: ...


@runtime_checkable
class Grounder(Protocol):
    """An open-vocabulary detector: boxes (N, 4) float32 pixel xyxy and scores (N,), best first."""

    def ground(self, frame: Frame, item: str, count: int) -> tuple[np.ndarray, np.ndarray]: ...
