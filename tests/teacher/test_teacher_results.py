"""A result's error is an exception: the day decides by its type, the pool stores its text."""

from __future__ import annotations

import numpy as np
import pytest
from teacher_kit import noise_frames

from vlmvac.pool.rows import experience_row, run_keys
from vlmvac.teacher import (
    AnswerParseError,
    BreakerOpen,
    DayStopped,
    GroundingFailed,
    NoBox,
    OverBudget,
    TeacherRefused,
    TeacherReply,
    TeacherStopped,
    TeacherUnavailable,
    TeacherWaitTooLong,
    query_frames,
)
from vlmvac.teacher.base import Status, TeacherResult, unavailable
from vlmvac.types import Frame


class LongerWait(TeacherWaitTooLong):
    """A stop error the day has never heard of by name."""


def _day(*errors: Exception, ok: int = 3) -> list[TeacherResult]:
    failed = [TeacherResult(f"x{i}", Status.FAILED, error=e) for i, e in enumerate(errors)]
    return failed + [TeacherResult(f"ok{i}", Status.OK) for i in range(ok)]


def test_a_subclass_of_a_stop_error_stops_the_day() -> None:
    # one failure in four is under the limit of a half: only its type can stop the day
    with pytest.raises(TeacherUnavailable) as e:
        unavailable(_day(LongerWait("Retry-After: 7200 s")), 0.5, "run-x day 1")
    assert "the endpoint asked to wait past the bound" in str(e.value)
    assert "first: LongerWait: Retry-After: 7200 s" in str(e.value)
    assert unavailable(_day(TeacherRefused("HTTP 401")), 0.5, "run-x day 1") is None


def test_a_subclass_of_an_open_breaker_stops_the_day_and_is_never_named_first() -> None:
    class Opened(BreakerOpen):
        pass

    class Stopped(TeacherStopped):
        pass

    # three failures are under the limit of five: only the breaker's type can stop the day
    day = _day(Opened("not asked: the circuit breaker opened"), Stopped("waiting"), ok=8)
    with pytest.raises(TeacherUnavailable) as e:
        unavailable([*day, TeacherResult("r", Status.FAILED, error=TeacherRefused("401"))], 5, "d")
    assert "(the circuit breaker opened; first: TeacherRefused: 401)" in str(e.value)
    assert str(e.value).endswith("fix the teacher and run it again")


def test_each_error_keeps_its_stored_text_and_whether_it_may_pass() -> None:
    cases = [
        (BreakerOpen("not asked: b"), "not asked: b", True),
        (DayStopped("not asked: d"), "not asked: d", True),
        (OverBudget("over the query budget of 2"), "over the query budget of 2", 1),
        (GroundingFailed("grounding failed: E: g", True), "grounding failed: E: g", 1),
        (GroundingFailed("grounding failed: E: g"), "grounding failed: E: g", False),
        (AnswerParseError("empty item", "a"), "empty item (answer: 'a')", 0),
        (NoBox("no box grounded for 'nails'"), "no box grounded for 'nails'", False),
        (TeacherRefused("HTTP 401"), "TeacherRefused: HTTP 401", False),
        (TeacherStopped("stopped"), "TeacherStopped: stopped", True),
        (RuntimeError("boom"), "RuntimeError: boom", False),
    ]
    for e, text, transient in cases:
        res = TeacherResult("f", Status.FAILED, error=e)
        row = experience_row(run_keys("r", "replay", 0, 1), res, "ab" * 32, False, None)
        assert (res.error_text, row["error"]) == (text, text)
        assert res.transient is bool(transient), e
    ok = TeacherResult("f", Status.OK)
    assert (ok.error_text, ok.transient) == ("", False)


def test_a_result_refuses_an_error_that_is_not_an_exception() -> None:
    with pytest.raises(TypeError, match="must be an exception"):
        TeacherResult("f", Status.PARSE_ERROR, error="over the limit")


def test_the_batch_gives_each_frame_its_error_type_and_text() -> None:
    class Refusing:
        name = "refusing"

        def ask(self, frame: Frame) -> TeacherReply:
            if frame.frame_id.endswith(("0", "1")):
                raise TeacherRefused("HTTP 401")
            return TeacherReply("nails, avoid, 1, wooden floor", 0.0)

    class Blind:
        def ground(self, frame: Frame, item: str, count: int):
            return np.zeros((0, 4), np.float32), np.zeros(0, np.float32)

    frames = noise_frames(5)
    res = query_frames(frames, Refusing(), Blind(), max_queries=4, concurrency=1, breaker=2)
    assert [type(r.error) for r in res] == [TeacherRefused] * 2 + [BreakerOpen] * 2 + [OverBudget]
    last = "TeacherRefused: HTTP 401"
    assert res[2].error_text == (
        f"not asked: the circuit breaker opened after 2 consecutive endpoint failures (last: {last})"
    )
    assert res[4].error_text == "over the query budget of 4" and res[4].status is Status.DEFERRED
    [unboxed] = query_frames(frames[2:3], Refusing(), Blind(), concurrency=1)
    assert unboxed.status is Status.NO_BOX and isinstance(unboxed.error, NoBox)
    assert unboxed.error_text == "no box grounded for 'nails'"
