"""Ask the teacher about a batch of frames, concurrently, within a query budget, never raising."""

from __future__ import annotations

import contextvars
import itertools
import logging
import threading
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from enum import Enum

from vlmvac.deadline import stopping
from vlmvac.teacher.base import (
    ENDPOINT_ERRORS,
    STOP_ERRORS,
    TRANSIENT_ERRORS,
    BreakerOpen,
    DayStopped,
    Grounder,
    GroundingFailed,
    NoBox,
    OverBudget,
    Status,
    Teacher,
    TeacherError,
    TeacherReply,
    TeacherResult,
)
from vlmvac.teacher.label import GROUND_THRESHOLD, to_label
from vlmvac.teacher.parse import AnswerParseError, ParsedAnswer, parse_answer
from vlmvac.types import Frame

log = logging.getLogger(__name__)

STATUSES = tuple(Status)


class Broken(Enum):
    """What one failed ask says about the endpoint."""

    NO = ""  # nothing: a reply, a parse error, or a failure of this frame alone
    ENDPOINT = "endpoint"  # counts towards the breaker
    STOP = "stop"  # stop asking now (a wait past the bound)

    def __bool__(self) -> bool:
        return self is not Broken.NO


def _ask(
    teacher: Teacher, frame: Frame
) -> tuple[TeacherReply | None, ParsedAnswer | None, Exception | None, Broken]:
    """(reply, parsed, error, broken) for one frame; runs in a worker thread.

    error: why there is no reply (a teacher failure) or no parsed answer (a parse error).
    """
    try:
        reply = teacher.ask(frame)
    except TeacherError as e:
        if isinstance(e, STOP_ERRORS):
            return None, None, e, Broken.STOP
        return None, None, e, Broken.ENDPOINT if isinstance(e, ENDPOINT_ERRORS) else Broken.NO
    except Exception as e:  # a broken teacher must not sink the batch
        log.exception(
            "teacher %s crashed on frame %s", getattr(teacher, "name", "?"), frame.frame_id
        )
        return None, None, e, Broken.NO
    try:
        return reply, parse_answer(reply.raw), None, Broken.NO
    except AnswerParseError as e:
        return reply, None, e, Broken.NO


def _finish(
    frame: Frame,
    grounder: Grounder,
    reply: TeacherReply | None,
    parsed: ParsedAnswer | None,
    error: Exception | None,
    threshold: float = GROUND_THRESHOLD,
) -> TeacherResult:
    """Ground and label an answered frame.

    An avoid answer whose item gets no box at or above the grounding `threshold` is "no_box":
    its label keeps the answer and no box, and is never trained on (a box is never invented).
    """
    if reply is None:
        return TeacherResult(frame.frame_id, Status.FAILED, error=error)
    res = TeacherResult(
        frame.frame_id,
        Status.PARSE_ERROR,
        reply.raw,
        None,
        error,
        reply.latency_s,
        reply.prompt_tokens,
        reply.completion_tokens,
        reply.cached,
        reply.model,
        reply.prompt_version,
    )
    if parsed is None:
        return res
    try:
        boxes = scores = None
        if parsed.action == "avoid":
            boxes, scores = grounder.ground(frame, parsed.item, parsed.count)
        res.label = to_label(parsed, boxes, frame.image.shape[:2], scores, threshold)
    except NoBox as e:
        res.label = to_label(parsed, None, frame.image.shape[:2])
        res.status, res.error = Status.NO_BOX, e
        return res
    except Exception as e:
        log.warning("grounding %r on frame %s failed: %s", parsed.item, frame.frame_id, e)
        why = f"grounding failed: {type(e).__name__}: {e}"
        return res.failed_with(GroundingFailed(why, isinstance(e, TRANSIENT_ERRORS)))
    res.status = Status.OK
    if parsed.action == "avoid" and len(res.label.boxes) == 0:
        res.status, res.error = Status.NO_BOX, NoBox(f"no box grounded for {parsed.item!r}")
    return res


def _work(
    teacher: Teacher, frame: Frame, grounder: Grounder | None, threshold: float
) -> tuple[TeacherResult | tuple, str]:
    """(the result, or what `_finish` needs for one, broken as `_ask` says); in a worker thread.

    With a `grounder` (one whose work is a network request) the frame is grounded here too.
    """
    reply, parsed, error, broken = _ask(teacher, frame)
    if grounder is None:
        return (reply, parsed, error), broken
    return _finish(frame, grounder, reply, parsed, error, threshold), broken


def _submit(
    pool: ThreadPoolExecutor,
    teacher: Teacher,
    frame: Frame,
    grounder: Grounder | None,
    threshold: float,
) -> Future:
    """`_work` in a worker thread that sees the caller's context variables (each its own copy):
    a teacher or throttle that reads settings or a logger from the context finds them there."""
    return pool.submit(contextvars.copy_context().run, _work, teacher, frame, grounder, threshold)


def query_frames(
    frames: list[Frame],
    teacher: Teacher,
    grounder: Grounder,
    max_queries: int | None = None,
    concurrency: int = 4,
    progress: bool = False,
    breaker: int = 0,
    threshold: float = GROUND_THRESHOLD,
) -> list[TeacherResult]:
    """Ask about the first `max_queries` frames (the rest are "deferred"), results in input order.

    At most `concurrency` questions are in flight; parse errors and transport failures are
    recorded in the results, never raised. Avoid answers are grounded in this thread (CPU work),
    or in the worker thread that asked when the grounder is `concurrent` (a request). After
    `breaker` consecutive endpoint failures (refused, unreachable, garbage, timeout, rate limited
    after the retries; 0: never) the frames not yet asked are not asked: they are "failed" with
    the reason. So it is after a `Retry-After` longer than the teacher's bound on a frame
    (`TeacherWaitTooLong`), at once. Either way the requests in flight end their backoff waits
    at once (`vlmvac.deadline.stopping`). `threshold`: the grounding threshold of the label rule
    (`vlmvac.teacher.label`).
    """
    if concurrency < 1:
        raise ValueError(f"concurrency must be >= 1, got {concurrency}")
    n_ask = len(frames) if max_queries is None else max(0, min(int(max_queries), len(frames)))
    results: list[TeacherResult | None] = [None] * len(frames)
    for i in range(n_ask, len(frames)):
        why = OverBudget(f"over the query budget of {n_ask}")
        results[i] = TeacherResult(frames[i].frame_id, Status.DEFERRED, error=why)
    bar = None
    if progress and n_ask:
        from tqdm import tqdm

        bar = tqdm(total=n_ask, desc="teacher", unit="frame", leave=False)
    remote = grounder if getattr(grounder, "concurrent", False) else None
    stop = threading.Event()
    pool = ThreadPoolExecutor(max_workers=min(concurrency, max(n_ask, 1)))
    try:
        with stopping(stop):
            todo = iter(range(n_ask))  # submitted as workers free up, so a breaker stops them
            pending: dict[Future, int] = {
                _submit(pool, teacher, frames[i], remote, threshold): i
                for i in itertools.islice(todo, concurrency)
            }
            streak, tripped = 0, None  # tripped: why the frames not yet asked are not asked
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    i = pending.pop(fut)
                    out, broken = fut.result()
                    res = (
                        out
                        if isinstance(out, TeacherResult)
                        else _finish(frames[i], grounder, *out, threshold)
                    )
                    results[i] = res
                    streak = streak + 1 if broken else 0
                    if tripped is None and broken is Broken.STOP:
                        tripped = DayStopped(
                            f"not asked: the day stopped asking ({res.error_text})"
                        )
                    elif tripped is None and breaker and streak >= breaker:
                        tripped = BreakerOpen(
                            f"not asked: the circuit breaker opened after {streak} consecutive "
                            f"endpoint failures (last: {res.error_text})"
                        )
                    if tripped is not None and not stop.is_set():
                        stop.set()
                        log.warning("teacher: %s", tripped)
                    if bar is not None:
                        bar.update(1)
                    if tripped is None:
                        for j in itertools.islice(todo, 1):
                            pending[_submit(pool, teacher, frames[j], remote, threshold)] = j
            for j in todo:
                results[j] = TeacherResult(frames[j].frame_id, Status.FAILED, error=tripped)
    except BaseException:
        # SIGTERM, Ctrl-C, a crash: the workers' waits and requests end now, not at their
        # deadline, and nobody waits for them here
        stop.set()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    else:
        pool.shutdown(wait=True)
    finally:
        if bar is not None:
            bar.close()
    return [r for r in results if r is not None]


def summarize(results: list[TeacherResult]) -> dict:
    """Counts per status, tokens actually spent (cache hits excluded) and mean latency of asks."""
    asked = [r for r in results if r.status.asked]
    fresh = [r for r in asked if not r.cached]
    out: dict = {s.value: sum(r.status is s for r in results) for s in STATUSES}
    out.update(
        cached=sum(r.cached for r in asked),
        prompt_tokens=sum(r.prompt_tokens for r in fresh),
        completion_tokens=sum(r.completion_tokens for r in fresh),
        mean_latency_s=(sum(r.latency_s for r in fresh) / len(fresh)) if fresh else 0.0,
    )
    return out
