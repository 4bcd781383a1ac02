"""OpenAIVLM against the loopback stub: request shape, retries, timeouts, budget, cache, redaction."""

from __future__ import annotations

import base64
import logging

import cv2
import numpy as np
import pytest
from openai_stub import Error, Hang, OpenAIStub, Reply, rate_limited

from vlmvac.teacher import (
    PROMPT_TEMPLATE,
    PROMPT_VERSION,
    CachedTeacher,
    ReplyCache,
    SimulatedGrounder,
    TeacherError,
    TeacherFailed,
    TeacherRateLimited,
    TeacherTimeout,
    TeacherWaitTooLong,
    query_frames,
    summarize,
)
from vlmvac.teacher.openai_vlm import OpenAIVLM, retry_after_s
from vlmvac.types import AVOID, Frame, Label

KEY = "sk-test-Zq8v3NnW1rTy5uIo9pAs"
GOOD = "nails, avoid, 2, wooden floor"


def frames(n: int) -> list[Frame]:
    out = []
    for i in range(n):
        img = np.random.default_rng(i).integers(0, 255, (24, 32, 3), dtype=np.uint8)
        boxes = np.array([[2, 2, 10, 10], [14, 4, 24, 12]], np.float32)
        truth = Label("nails", "avoid", 2, "wooden floor", boxes, np.full(2, AVOID))
        out.append(Frame(f"f{i}", img, 1, "wooden floor", truth))
    return out


def vlm(stub: OpenAIStub, sleeps: list[float] | None = None, **kw) -> OpenAIVLM:
    kw.setdefault("timeout_s", 5.0)
    sleep = sleeps.append if sleeps is not None else (lambda s: None)
    return OpenAIVLM(base_url=stub.base_url, api_key=KEY, sleep=sleep, **kw)


def test_well_formed_request_and_reply() -> None:
    with OpenAIStub([Reply(GOOD, prompt_tokens=321, completion_tokens=11)]) as stub:
        frame = frames(1)[0]
        reply = vlm(stub, model="gpt-4o").ask(frame)
    assert reply.raw == GOOD and (reply.prompt_tokens, reply.completion_tokens) == (321, 11)
    assert reply.model == "gpt-4o-stub" and reply.prompt_version == PROMPT_VERSION
    assert 0 < reply.latency_s < 5 and not reply.cached
    (req,) = stub.requests
    assert req.path == "/v1/chat/completions"
    assert req.headers["authorization"] == f"Bearer {KEY}"
    body = req.body
    assert body["model"] == "gpt-4o" and body["temperature"] == 0
    text, image = body["messages"][0]["content"]
    assert text == {"type": "text", "text": PROMPT_TEMPLATE}
    url = image["image_url"]["url"]
    assert url.startswith("data:image/png;base64,")
    png = np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8)
    decoded = cv2.cvtColor(cv2.imdecode(png, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    assert np.array_equal(decoded, frame.image)  # lossless, RGB order kept


def test_sloppy_garbage_and_good_replies_through_query_frames() -> None:
    script = [
        Reply("Sure! Here it is: Nails, AVOID, two items, Wood Floor."),
        Reply("I cannot see the floor clearly."),
        Reply("crumbs, suck, 1, gray carpet"),
    ]
    with OpenAIStub(script) as stub:
        res = query_frames(frames(3), vlm(stub), SimulatedGrounder(), concurrency=1)
    assert [r.status for r in res] == ["ok", "parse_error", "ok"]
    assert res[0].label.item == "nails" and len(res[0].label.boxes) == 2
    assert res[1].raw == "I cannot see the floor clearly." and res[1].label is None
    assert res[2].label.boxes.tolist() == [[0, 0, 32, 24]]


def test_429_retry_after_is_honoured() -> None:
    sleeps: list[float] = []
    with OpenAIStub([rate_limited(2.5), rate_limited(), Reply(GOOD)]) as stub:
        reply = vlm(stub, sleeps, backoff_s=0.5).ask(frames(1)[0])
    assert reply.raw == GOOD and len(stub.requests) == 3
    assert sleeps == [2.5, 1.0]  # Retry-After first, then exponential backoff 0.5 * 2**1


def test_429_forever_backs_off_exponentially_then_gives_up() -> None:
    sleeps: list[float] = []
    with (
        OpenAIStub(default=rate_limited()) as stub,
        pytest.raises(TeacherRateLimited, match="after 4 attempts"),
    ):
        vlm(stub, sleeps, max_retries=3, backoff_s=0.5, max_backoff_s=1.5).ask(frames(1)[0])
    assert len(stub.requests) == 4 and sleeps == [0.5, 1.0, 1.5]


def test_retry_after_within_the_frame_bound_is_waited_past_it_fails_at_once() -> None:
    sleeps: list[float] = []
    with OpenAIStub([rate_limited(10), Reply(GOOD)]) as stub:
        vlm(stub, sleeps, max_backoff_s=7).ask(frames(1)[0])  # bound: 2 x 5 + 5 = 15 s
    assert sleeps == [10.0]  # max_backoff_s caps our own backoff, not the server's ask
    with (
        OpenAIStub([rate_limited(120), Reply(GOOD)]) as stub,
        pytest.raises(TeacherWaitTooLong, match="wait 120s .Retry-After., past the 15s bound"),
    ):
        vlm(stub, sleeps).ask(frames(1)[0])
    assert len(stub.requests) == 1 and sleeps == [10.0]
    assert retry_after_s({"retry-after-ms": "250"}) == 0.25
    assert retry_after_s({"retry-after": "3"}) == 3.0
    assert retry_after_s({"retry-after": "Wed, 21 Oct 2015 07:28:00 GMT"}) == 0.0
    assert retry_after_s({"retry-after": "soon"}) is None and retry_after_s({}) is None


def test_500_is_retried_and_400_is_not() -> None:
    sleeps: list[float] = []
    with OpenAIStub([Error(500), Error(503), Reply(GOOD)]) as stub:
        assert vlm(stub, sleeps).ask(frames(1)[0]).raw == GOOD
    assert len(stub.requests) == 3 and sleeps == [1.0, 2.0]
    with (
        OpenAIStub(default=Error(500, "upstream exploded")) as stub,
        pytest.raises(TeacherFailed, match="HTTP 500.*upstream exploded"),
    ):
        vlm(stub, max_retries=2).ask(frames(1)[0])
    assert len(stub.requests) == 3
    with (
        OpenAIStub([Error(400, "bad image")]) as stub,
        pytest.raises(TeacherFailed, match="HTTP 400"),
    ):
        vlm(stub).ask(frames(1)[0])
    assert len(stub.requests) == 1


@pytest.mark.slow
def test_timeout_is_retried_then_raises_teacher_timeout() -> None:
    sleeps: list[float] = []
    with (
        OpenAIStub(default=Hang(5)) as stub,
        pytest.raises(TeacherTimeout, match="timed out after 0.3s"),
    ):
        vlm(stub, sleeps, timeout_s=0.3, max_retries=1).ask(frames(1)[0])
    assert len(stub.requests) == 2 and sleeps == [1.0]
    with OpenAIStub([Hang(5), Reply(GOOD)]) as stub:
        assert vlm(stub, timeout_s=0.3).ask(frames(1)[0]).raw == GOOD


def test_budget_defers_and_failures_are_recorded() -> None:
    with OpenAIStub([Reply(GOOD), Error(401, "nope")]) as stub:
        res = query_frames(frames(5), vlm(stub), SimulatedGrounder(), max_queries=2, concurrency=1)
    assert len(stub.requests) == 2
    assert [r.status for r in res] == ["ok", "failed", "deferred", "deferred", "deferred"]
    assert "TeacherRefused" in res[1].error_text and "401" in res[1].error_text


def test_cache_second_run_sends_no_requests_and_tokens_add_up(tmp_path) -> None:
    fs = frames(4)
    with OpenAIStub(default=Reply(GOOD, prompt_tokens=300, completion_tokens=10)) as stub:
        teacher = CachedTeacher(vlm(stub), ReplyCache(tmp_path))
        first = query_frames(fs, teacher, SimulatedGrounder())
        assert len(stub.requests) == 4
        second = query_frames(fs, teacher, SimulatedGrounder())
        assert len(stub.requests) == 4
        third = query_frames(
            fs,
            CachedTeacher(vlm(stub, model="gpt-4o-mini"), ReplyCache(tmp_path)),
            SimulatedGrounder(),
            max_queries=1,
        )
        assert len(stub.requests) == 5  # another model is another cache key
    assert all(r.cached for r in second) and not any(r.cached for r in first)
    assert [r.label.boxes.tolist() for r in first] == [r.label.boxes.tolist() for r in second]
    s1, s2 = summarize(first), summarize(second)
    assert (s1["ok"], s1["prompt_tokens"], s1["completion_tokens"]) == (4, 1200, 40)
    assert (s2["cached"], s2["prompt_tokens"]) == (4, 0)
    assert third[0].status == "ok" and not third[0].cached


def test_concurrency_puts_requests_in_flight_together() -> None:
    with OpenAIStub(default=Reply(GOOD), latency_s=0.15) as stub:
        res = query_frames(frames(8), vlm(stub), SimulatedGrounder(), concurrency=4)
    assert all(r.status == "ok" for r in res) and stub.max_in_flight == 4


def test_api_key_never_leaks(caplog, monkeypatch) -> None:
    caplog.set_level(logging.DEBUG)
    seen: list[str] = []
    script = [Error(500, "server saw key {api_key}"), Error(401, "Incorrect API key: {api_key}")]
    with OpenAIStub(script) as stub:
        teacher = vlm(stub)
        with pytest.raises(TeacherFailed) as info:
            teacher.ask(frames(1)[0])
        res = query_frames(frames(1), teacher, SimulatedGrounder())
    assert stub.requests[0].headers["authorization"].endswith(KEY)  # it was really sent
    seen += [str(info.value), repr(info.value), repr(teacher), caplog.text, res[0].error_text]
    seen.append(repr(info.value.__context__) + repr(info.value.__cause__))
    assert "[REDACTED]" in str(info.value)
    for text in seen:
        assert KEY not in text and "Zq8v3" not in text
    # no connection at all: still no key
    dead = OpenAIVLM(base_url="http://127.0.0.1:9/v1", api_key=KEY, max_retries=0, timeout_s=2)
    with pytest.raises(TeacherFailed) as info:
        dead.ask(frames(1)[0])
    assert KEY not in str(info.value) and KEY not in caplog.text
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    with pytest.raises(TeacherError, match="OPENAI_API_KEY"):
        OpenAIVLM()
    monkeypatch.setenv("OPENAI_API_KEY", KEY)
    assert KEY not in repr(OpenAIVLM())
