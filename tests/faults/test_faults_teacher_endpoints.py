"""A teacher that refuses or dies (issue 11): the OpenAI embedder's garbage, a broken endpoint and
the breaker, failures by kind, failed days; a reply that echoes the key is stored masked."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from fixtures.faults import GOOD
from teacher_kit import noise_frames, stub_vlm
from tiny import teacher_cfg

from vlmvac.pool import (
    Pool,
)
from vlmvac.teacher import SimulatedGrounder
from vlmvac.teacher.base import (
    BreakerOpen,
    DayStopped,
    GroundingFailed,
    TeacherError,
    TeacherRefused,
    TeacherReply,
    TeacherServerError,
    TeacherTimeout,
    TeacherWaitTooLong,
    unavailable,
)
from vlmvac.teacher.query import query_frames
from vlmvac.types import Frame

# ---------------------------------------------------------------- the OpenAI embedder

TEXTS = ["nails, avoid, 2, wooden floor", "crumbs, suck, 1, gray carpet"]


def _items(*vectors) -> bytes:
    import json

    data = [{"object": "embedding", "index": i, "embedding": v} for i, v in enumerate(vectors)]
    return json.dumps({"object": "list", "data": data, "model": "m"}).encode()


@pytest.mark.parametrize(
    ("reply", "why"),
    [
        (b"<html>oops</html>", "no embeddings"),
        (b"not json", "no embeddings"),
        (b'{"object": "list"}', "no embeddings"),
        (b'{"data": "nope"}', "no embeddings"),
        (_items([0.1, 0.2]), "1 embeddings, not one per text"),
        (_items([0.1, 0.2], [0.1, 0.2, 0.3]), r"vectors of lengths \[2, 3\]"),
        (_items([0.1, 0.2], []), "embedding 1 that is not a list of finite numbers"),
        (_items([0.1, "x"], [0.1, 0.2]), "embedding 0 that is not"),
        (_items([0.1, 1e400], [0.1, 0.2]), "embedding 0 that is not"),
    ],
)
def test_an_embeddings_reply_without_usable_vectors_is_one_clear_error(
    tmp_path: Path, reply: bytes, why: str
) -> None:
    from openai_stub import OpenAIStub, Raw

    from vlmvac.embed import EmbedderError, OpenAIEmbedder

    ctype = "text/html" if reply.startswith(b"<") else "application/json"
    with OpenAIStub(embed=[Raw(reply, ctype)]) as stub:
        e = OpenAIEmbedder(base_url=stub.base_url, api_key="sk-x", cache_dir=tmp_path / "c")
        with pytest.raises(EmbedderError, match=why) as err:
            e.embed(TEXTS)
        assert "\n" not in str(err.value) and stub.base_url in str(err.value)
        assert not list((tmp_path / "c").rglob("*.json"))  # no vector of that reply is kept
        assert e.embed(TEXTS).shape == (2, 8)  # the next good reply is used
        assert stub.embed_requests == 2


def test_an_embedder_error_body_is_redacted_like_the_teachers(tmp_path: Path) -> None:
    from openai_stub import Error, OpenAIStub

    from vlmvac.embed import EmbedderError, OpenAIEmbedder

    key = "sk-proj-Zq8v3NnW1rTy5uIo9pAs"
    with OpenAIStub(embed=[Error(401, "Incorrect API key provided: {api_key}")]) as stub:
        e = OpenAIEmbedder(base_url=stub.base_url, api_key=key, max_retries=0)
        with pytest.raises(EmbedderError, match="HTTP 401: .*Incorrect API key") as err:
            e.embed(TEXTS)
    assert key not in str(err.value) and "[REDACTED]" in str(err.value)
    assert err.value.__context__ is None and err.value.__cause__ is None  # nor kept beside it


def test_a_garbage_embeddings_reply_stops_the_day_with_nothing_written(tmp_path: Path) -> None:
    from openai_stub import OpenAIStub, Raw, Reply

    from vlmvac.embed import EmbedderError
    from vlmvac.pipeline.day import Day
    from vlmvac.pipeline.runs import day_done

    suck = Reply("crumbs, suck, 1, gray carpet")  # always "ok", so always embedded
    with OpenAIStub(default=suck, embed=[Raw(b"{}", "application/json")]) as stub:
        cfg = teacher_cfg(tmp_path, stub.base_url, embedder="openai")
        with pytest.raises(EmbedderError, match="no embeddings"):
            Day.run(cfg, 1)
        pool = Pool(cfg.storage)
        for table in ("runs", "frames", "experiences", "daily_metrics"):
            assert pool.read(table).num_rows == 0, table
        assert not day_done(cfg, 1)
        assert Day.run(cfg, 1)["failed"] == 0 and day_done(cfg, 1)  # the endpoint came back


@pytest.mark.slow
def test_cli_a_garbage_embeddings_reply_is_one_line_and_exit_1(
    tmp_path: Path, fresh_prefect_home: Path
) -> None:
    import os
    import subprocess
    import sys

    from openai_stub import OpenAIStub, Raw, Reply

    env = {k: v for k, v in os.environ.items() if k not in ("PREFECT_API_URL", "OPENAI_API_KEY")}
    env["PREFECT_HOME"] = str(fresh_prefect_home)
    store = tmp_path / "store"
    suck = Reply("crumbs, suck, 1, gray carpet")
    with OpenAIStub(default=suck, embed=[Raw(b"<html>oops</html>", "text/html")] * 9) as stub:
        argv = ["backfill", "--days", "1", "--frames-per-day", "6", "--epochs", "1"]
        argv += ["--embedder", "openai", "--base", "scratch", "--workers", "1", "--methods"]
        argv += ["naive", "--teacher", "openai", "--grounder", "simulated", "--gate-threshold"]
        argv += ["1.0", "--teacher-base-url", stub.base_url, "--storage", str(store)]
        proc = subprocess.run(
            [sys.executable, "-m", "flows.cli", *argv],
            cwd=Path(__file__).resolve().parents[2],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert last.startswith("vlmvac backfill: the embedder") and "no embeddings reply" in last, last
    assert Pool(store).read("experiences").num_rows == 0


# ---------------------------------------------------------------- a dead or refusing teacher


def _dead_url() -> str:
    import socket

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"http://127.0.0.1:{port}/v1"


@pytest.mark.slow
@pytest.mark.parametrize(
    ("action", "kw", "per_frame", "says"),
    [
        ("401", {}, 1, "TeacherRefused: .*HTTP 401"),
        ("404", {}, 1, "TeacherRefused: .*HTTP 404"),
        ("500", {"max_retries": 2}, 3, "TeacherServerError: .*HTTP 500"),
        ("empty", {}, 1, "TeacherBadReply"),
        ("html", {}, 1, "TeacherBadReply"),
        ("json", {}, 1, "TeacherBadReply"),
        ("hang", {"timeout_s": 0.2}, 2, "TeacherTimeout"),
        ("refused", {}, 2, "TeacherUnreachable: .*connection error"),
    ],
)
def test_a_broken_endpoint_trips_the_breaker_and_never_looks_ok(
    action: str, kw: dict, per_frame: int, says: str
) -> None:
    from openai_stub import Error, Hang, OpenAIStub, Raw

    actions = {
        "401": Error(401, "Incorrect API key"),
        "404": Error(404, "The model does not exist"),
        "500": Error(500),
        "empty": Raw(b""),
        "html": Raw(b"<html><body>captive portal</body></html>"),
        "json": Raw(b'{"hello": 1}', "application/json"),
        "hang": Hang(5),
        "refused": Error(200),  # unused: the teacher points at a dead port
    }
    with OpenAIStub(default=actions[action]) as stub:
        url = _dead_url() if action == "refused" else stub
        res = query_frames(
            noise_frames(8), stub_vlm(url, **kw), SimulatedGrounder(), concurrency=1, breaker=3
        )
        asked = len(stub.requests)
    assert [r.status for r in res] == ["failed"] * 8
    assert all(re.search(says, r.error_text) for r in res[:3])
    assert all("circuit breaker opened after 3" in r.error_text for r in res[3:])
    assert asked == (0 if action == "refused" else 3 * per_frame)


@pytest.mark.parametrize(
    ("raises", "transient", "not_asked"),
    [
        (TeacherTimeout("every attempt timed out"), True, BreakerOpen),
        (TeacherServerError("HTTP 503"), True, BreakerOpen),
        (TeacherWaitTooLong("Retry-After: 3600 s"), True, DayStopped),
        (TeacherRefused("HTTP 401"), False, BreakerOpen),
        (RuntimeError("boom"), False, RuntimeError),
    ],
)
def test_a_failure_carries_its_kind_and_whether_asking_later_may_help(
    raises: Exception, transient: bool, not_asked: type[Exception]
) -> None:
    from vlmvac.teacher import TeacherUnavailable

    class Failing:
        name = "failing"

        def ask(self, frame: Frame) -> TeacherReply:
            raise raises

    res = query_frames(noise_frames(4), Failing(), SimulatedGrounder(), concurrency=1, breaker=2)
    kind = type(raises).__name__
    assert (res[0].status, res[0].error, res[0].transient) == ("failed", raises, transient)
    assert res[0].error_text == f"{kind}: {raises}"  # the text users see
    assert type(res[-1].error) is not_asked and res[-1].status == "failed"
    with pytest.raises(TeacherUnavailable) as e:
        unavailable(res, 0.5, "run-x day 1")
    again = "run it again later" if transient else "fix the teacher and run it again"
    assert str(e.value).startswith("run-x day 1: the teacher failed on 4 of 4 frames")
    assert str(e.value).endswith(f"the day is not done: {again}") and not e.value.transient
    assert f"first: {kind}: {raises}" in str(e.value)


def test_a_grounding_failure_is_its_own_kind_and_keeps_its_cause() -> None:
    class Grounder:
        def ground(self, frame: Frame, item: str, count: int):
            raise TeacherTimeout("the grounder timed out")

    class Teacher:
        name = "nails"

        def ask(self, frame: Frame) -> TeacherReply:
            return TeacherReply("nails, avoid, 1, wooden floor", 0.0)

    [res] = query_frames(noise_frames(1), Teacher(), Grounder(), concurrency=1)
    assert res.error_text == "grounding failed: TeacherTimeout: the grounder timed out"
    assert (res.status, type(res.error), res.transient) == ("failed", GroundingFailed, True)
    assert unavailable([res], 1, "run-x day 1") is None  # one failure is not over the limit of 1


def test_deterministic_errors_are_not_retried() -> None:
    from openai_stub import Error, OpenAIStub

    for status in (400, 401, 403, 404, 422):
        sleeps: list[float] = []
        with OpenAIStub(default=Error(status)) as stub:
            with pytest.raises(TeacherError, match=f"HTTP {status}"):
                stub_vlm(stub, sleeps).ask(noise_frames(1)[0])
            assert len(stub.requests) == 1 and sleeps == []


def test_a_refusing_teacher_fails_the_day_with_nothing_written(tmp_path: Path) -> None:
    from openai_stub import Error, OpenAIStub

    from vlmvac.pipeline.day import Day
    from vlmvac.pipeline.runs import day_done
    from vlmvac.teacher import TeacherUnavailable

    with OpenAIStub(default=Error(401, "Incorrect API key provided: {api_key}")) as stub:
        cfg = teacher_cfg(tmp_path, stub.base_url, teacher_breaker=2, teacher_concurrency=1)
        with pytest.raises(TeacherUnavailable, match="circuit breaker.*HTTP 401") as e:
            Day.run(cfg, 1)
        assert len(stub.requests) == 2 and not e.value.transient
    assert "sk-" not in str(e.value) and "not done" in str(e.value)
    pool = Pool(cfg.storage)
    assert pool.read("daily_metrics").num_rows == 0 and pool.read("experiences").num_rows == 0
    assert pool.read("runs").num_rows == 0  # nor the settings of a day that did nothing
    assert not day_done(cfg, 1)


@pytest.mark.slow
def test_a_few_failures_leave_the_day_not_done_and_a_rerun_asks_them_again(
    tmp_path: Path,
) -> None:
    from openai_stub import Error, OpenAIStub, Reply

    from vlmvac.pipeline.day import Day
    from vlmvac.pipeline.runs import day_done

    sick = [Error(400, "bad image"), Error(500), Error(500), Error(500), Error(500), Error(500)]
    with OpenAIStub(sick, default=Reply(GOOD)) as stub:
        cfg = teacher_cfg(tmp_path, stub.base_url, teacher_concurrency=1)
        row = Day.run(cfg, 1)  # frame 0: 400, frame 1: 500 x5 (out of retries), 4 answered
        assert (row["failed"], row["queries"], row["frames"]) == (2, 4, 6)
        assert not day_done(cfg, 1)
        n = len(stub.requests)
        row = Day.run(cfg, 1)  # the 4 answers come from the cache: only the 2 failed are asked
        assert len(stub.requests) - n == 2
        assert (row["failed"], row["queries"]) == (0, 6) and day_done(cfg, 1)
    exp = Pool(cfg.storage).read("experiences").to_pylist()
    # every frame answered; "nails" on a frame without nails gets no box (never invented)
    assert len(exp) == 6 and {e["status"] for e in exp} <= {"ok", "no_box"}
    assert all(e["raw_answer"] == GOOD for e in exp)


def test_past_the_failure_threshold_the_day_fails(tmp_path: Path) -> None:
    from openai_stub import Error, OpenAIStub, Reply

    from vlmvac.pipeline.day import Day
    from vlmvac.teacher import TeacherUnavailable

    with OpenAIStub([Error(400)] * 2, default=Reply(GOOD)) as stub:
        cfg = teacher_cfg(tmp_path, stub.base_url, teacher_concurrency=1, max_teacher_failures=1)
        with pytest.raises(TeacherUnavailable, match="2 of 6 frames.*max-teacher-failures"):
            Day.run(cfg, 1)
    assert Pool(cfg.storage).read("frames").num_rows == 0


def test_query_teacher_retries_only_transient_failures() -> None:
    from prefect.states import Failed

    from flows.day import _transient
    from vlmvac.teacher import TeacherUnavailable

    def state(e: Exception):
        return Failed(data=e)

    assert not _transient(None, None, state(TeacherUnavailable("bad key", transient=False)))
    assert _transient(None, None, state(TeacherUnavailable("503s", transient=True)))
    assert _transient(None, None, state(OSError("disk hiccup")))


# ---------------------------------------------------------------- a reply that echoes the key

ECHOED = "test-echo-Zq8v3NnW1rTy5uIo9pAs"  # no sk- prefix: only the exact-key rule masks it


def _stored_text(root: Path) -> bytes:
    """Every file's bytes under `root`, plus every Parquet file's values decoded (compressed
    pages would hide a string from a byte search)."""
    import pyarrow.parquet as pq

    out = []
    for p in sorted(root.rglob("*")):
        if p.is_file():
            out.append(p.read_bytes())
            if p.suffix == ".parquet":
                out.append(str(pq.read_table(p).to_pylist()).encode())
    return b"\n".join(out)


def test_a_reply_that_echoes_the_key_is_stored_and_cached_masked(
    tmp_path: Path, monkeypatch
) -> None:
    from openai_stub import OpenAIStub, Reply

    from vlmvac.pipeline.day import Day

    monkeypatch.setenv("OPENAI_API_KEY", ECHOED)
    answers = [
        Reply("nails, avoid, 1, wooden floor", model="gpt-4o-{api_key}"),
        Reply("Authorization: Bearer {api_key}"),  # a parse error: raw answer and error stored
        Reply("{api_key}, avoid, 1, wooden floor"),  # the key as the item
    ]
    ground = [
        Reply('{"boxes": [[1, 1, 20, 20]], "auth": "Bearer {api_key}"}'),
        Reply("I see no {api_key} here"),  # no box: the answer is quoted in the error
    ]
    with OpenAIStub(answers, default=Reply(GOOD), ground=ground) as stub:
        cfg = teacher_cfg(
            tmp_path,
            stub.base_url,
            grounder="vlm",
            grounder_box_format="pixels",
            teacher_concurrency=1,
        )
        Day.run(cfg, 1)
        assert stub.requests[0].headers["authorization"] == f"Bearer {ECHOED}"
        assert len(stub.ground_requests) >= 2
    exp = Pool(cfg.storage).read("experiences").to_pylist()
    assert {e["status"] for e in exp} >= {"ok", "parse_error"}
    assert any("[REDACTED]" in (e["raw_answer"] or "") for e in exp)
    assert any("[REDACTED]" in (e["error"] or "") for e in exp)
    cached = list((cfg.storage / "teacher_cache").rglob("*.json"))
    assert len(cached) >= 5 and b"[REDACTED]" in b"".join(p.read_bytes() for p in cached)
    stored = _stored_text(cfg.storage)
    for text in (ECHOED, ECHOED.lower(), "Zq8v3"):
        assert text.encode() not in stored, text


def test_a_cache_written_before_masking_gives_its_replies_masked(tmp_path: Path) -> None:
    from openai_stub import OpenAIStub, Reply

    from vlmvac.teacher import CachedTeacher, ReplyCache
    from vlmvac.teacher.cache import cache_key

    frame = noise_frames(1)[0]
    cache = ReplyCache(tmp_path / "cache")
    with OpenAIStub(default=Reply(GOOD)) as stub:
        vlm = stub_vlm(stub)
        key = cache_key(frame.image, vlm.prompt_version, vlm.model, vlm.base_url)
        cache.put(key, TeacherReply(f"{GOOD} sk-test", 0.1, model="gpt-4o"))
        reply = CachedTeacher(vlm, cache).ask(frame)
        assert reply.cached and reply.raw == f"{GOOD} [REDACTED]" and not stub.requests


def test_words_that_hold_sk_are_not_masked() -> None:
    from vlmvac.teacher.openai_vlm import redact

    assert redact("desk-drawer, avoid, 1, wooden floor") == "desk-drawer, avoid, 1, wooden floor"
    assert redact("key sk-proj-abcdef123 seen") == "key [REDACTED] seen"
    assert redact("the key is abc123", "abc123") == "the key is [REDACTED]"
