"""A teacher that lies, refuses or dies (issue 11): parse errors, reasoning text, box numbers past
float range, the breaker, failed days and the reply cache."""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np
import pytest
from fixtures.faults import GOOD
from tiny import teacher_cfg

from vlmvac.pool import (
    Pool,
)
from vlmvac.teacher import AnswerParseError, SimulatedGrounder, parse_answer
from vlmvac.teacher.base import (
    BREAKER_OPEN,
    DAY_STOPPED,
    GROUNDING,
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

# ---------------------------------------------------------------- teacher replies


@pytest.mark.parametrize(
    ("reply", "why"),
    [
        ("nail, avoid, 1, " + "wooden floor " * 160_000, "over the 4000-character limit"),
        ("x" * 2_000_000, "over the 4000-character limit"),
        ("nail, avoid, 1, " + "very " * 60 + "wooden floor", "floor description is"),
        ("nail" + "s" * 80 + ", avoid, 1, wooden floor", "item is"),
    ],
)
def test_an_oversized_reply_is_a_parse_error_with_the_reason(reply: str, why: str) -> None:
    with pytest.raises(AnswerParseError) as e:
        parse_answer(reply)
    assert why in e.value.message and len(str(e.value)) < 400


def test_an_oversized_reply_is_recorded_as_parse_error_not_ok() -> None:
    class Chatty:
        name = "chatty"

        def ask(self, frame: Frame) -> TeacherReply:
            return TeacherReply("nail, avoid, 1, " + "wooden floor " * 160_000, 0.1)

    frame = Frame("f1", np.zeros((8, 8, 3), np.uint8), 1)
    [res] = query_frames([frame], Chatty(), SimulatedGrounder(), concurrency=1)
    assert res.status == "parse_error" and res.label is None and "limit" in res.error
    assert parse_answer("nail, avoid, 1, " + "wooden floor").floor == "wooden floor"  # still fine


@pytest.mark.parametrize(
    "reply",
    [
        "<think> I see nails, avoid, 2, wooden floor ...",  # cut at max_tokens mid-thought
        "<think>nails, avoid, 2, wooden floor</think>\n   ",
        "nails, avoid, 2, wooden floor</think>",  # the opening tag was in the prompt
    ],
)
def test_reasoning_text_is_never_an_answer(reply: str) -> None:
    with pytest.raises(AnswerParseError, match="no answer besides the reasoning"):
        parse_answer(reply)


def test_the_answer_after_the_reasoning_is_read() -> None:
    answer = parse_answer("<think>nails, avoid, 2, wooden floor?</think>\ncrumbs, suck, 1, carpet")
    assert (answer.item, answer.action, answer.count) == ("crumbs", "suck", 1)


def test_an_unclosed_reasoning_block_leaves_no_box() -> None:
    from openai_stub import OpenAIStub, Reply

    from vlmvac.teacher import OpenAIVLM, VLMGrounder

    frames = _frames(2)
    cut = "<think> the box is [1, 1, 8, 8] ... or (1,1),(8,8) maybe, let me look again at"
    with OpenAIStub(
        [Reply("<think> I see nails, avoid, 2, wooden floor, so"), Reply(GOOD)],
        ground=[Reply(cut)],
    ) as stub:
        vlm = OpenAIVLM("m", base_url=stub.base_url, timeout_s=5.0)
        res = query_frames(frames, vlm, VLMGrounder(vlm), concurrency=1)
    assert [r.status for r in res] == ["parse_error", "no_box"]
    assert res[0].label is None and len(res[1].label.boxes) == 0


HUGE = "1" + "0" * 400  # past float range: float() of it raises OverflowError


def test_a_grounding_reply_past_float_range_fails_the_frame_and_is_asked_again(
    tmp_path: Path,
) -> None:
    """The broken reply is kept in teacher_cache/ as data: a re-run re-parses it, and asks again
    when it still does not parse; the re-asked frames replace their rows, never add to them."""
    from openai_stub import OpenAIStub, Reply

    from vlmvac.pipeline.day import Day
    from vlmvac.pipeline.runs import day_done

    broken = Reply(f'{{"boxes": [[{HUGE}, 1, 8, 8]]}}')
    with OpenAIStub(
        default=Reply(GOOD),
        ground=[broken, broken],
        ground_default=Reply('{"boxes": [[1, 1, 8, 8]]}'),
    ) as stub:
        cfg = teacher_cfg(tmp_path, stub.base_url, grounder="vlm", teacher_concurrency=1)
        row = Day.run(cfg, 1)
        assert (row["failed"], row["frames"]) == (2, 6) and not day_done(cfg, 1)
        failed = [
            e for e in Pool(cfg.storage).read("experiences").to_pylist() if e["status"] == "failed"
        ]
        assert len(failed) == 2 and all("no coordinate" in e["error"] for e in failed)
        asked, grounded = len(stub.requests), len(stub.ground_requests)
        row = Day.run(cfg, 1)  # the server is fixed: the 2 broken replies are asked again
        assert len(stub.ground_requests) - grounded == 2
        assert len(stub.requests) - asked == 2  # the teacher's answers came from the cache
        assert row["failed"] == 0 and day_done(cfg, 1)
    exp = Pool(cfg.storage).read("experiences").to_pylist()
    assert len(exp) == 6 and {e["status"] for e in exp} == {"ok"}


def test_a_negative_integer_past_float_range_is_named_minus_inf() -> None:
    from vlmvac.teacher.vlm_ground import BoxParseError, parse_boxes

    with pytest.raises(BoxParseError, match=r"no coordinate: \[-inf, 20, 50, 60\]"):
        parse_boxes(f'{{"boxes": [[-{HUGE}, 20, 50, 60]]}}', 96, 96, box_format="pixels")


def test_a_day_failed_by_the_parser_finishes_from_the_cache_once_the_parser_is_fixed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from openai_stub import OpenAIStub, Reply

    from vlmvac.pipeline.day import Day
    from vlmvac.pipeline.runs import day_done
    from vlmvac.teacher import vlm_ground

    real = vlm_ground.parse_boxes

    def old_parser(text: str, *a, **kw):  # a parser that could not read Qwen's bbox_2d
        if "bbox_2d" in text:
            raise vlm_ground.BoxParseError("no coordinate (an old parser)")
        return real(text, *a, **kw)

    qwen = Reply('[{"bbox_2d": [1, 1, 8, 8]}]')
    with OpenAIStub(
        default=Reply(GOOD), ground=[qwen, qwen], ground_default=Reply('{"boxes": [[1, 1, 8, 8]]}')
    ) as stub:
        cfg = teacher_cfg(tmp_path, stub.base_url, grounder="vlm", teacher_concurrency=1)
        monkeypatch.setattr(vlm_ground, "parse_boxes", old_parser)
        assert Day.run(cfg, 1)["failed"] == 2 and not day_done(cfg, 1)
        monkeypatch.setattr(vlm_ground, "parse_boxes", real)  # the parser is fixed
        asked = len(stub.requests)
        row = Day.run(cfg, 1)
        assert len(stub.requests) == asked  # both answers, and both boxes, from the cache
        assert row["failed"] == 0 and day_done(cfg, 1)
    exp = Pool(cfg.storage).read("experiences").to_pylist()
    assert len(exp) == 6 and {e["status"] for e in exp} == {"ok"}


def test_a_cached_reply_the_parser_reads_is_not_asked_again(tmp_path: Path) -> None:
    from openai_stub import OpenAIStub, Reply

    from vlmvac.teacher import CachedTeacher, ReplyCache

    cache, frame = ReplyCache(tmp_path / "cache"), _frames(1)[0]
    with OpenAIStub([Reply("one"), Reply("two")], default=Reply("three")) as stub:
        fussy = CachedTeacher(_vlm(stub), cache, usable=lambda r: r.raw != "one")
        assert fussy.ask(frame).raw == "one"  # a fresh reply is returned (and kept) as is
        assert fussy.ask(frame).raw == "two" and len(stub.requests) == 2  # the kept one re-asked
        hit = fussy.ask(frame)
        assert hit.raw == "two" and hit.cached and len(stub.requests) == 2
        assert CachedTeacher(_vlm(stub), cache).ask(frame).raw == "two"  # the new one replaced it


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
            cwd=Path(__file__).resolve().parents[1],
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


def _vlm(stub, sleeps: list[float] | None = None, **kw):
    from vlmvac.teacher import OpenAIVLM

    sleep = sleeps.append if sleeps is not None else lambda s: None
    url = stub if isinstance(stub, str) else stub.base_url
    return OpenAIVLM(base_url=url, api_key="sk-test", sleep=sleep, **kw)


def _frames(n: int) -> list[Frame]:
    rng = np.random.default_rng(0)
    return [Frame(f"f{i}", rng.integers(0, 255, (16, 16, 3), np.uint8), 1) for i in range(n)]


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
            _frames(8), _vlm(url, **kw), SimulatedGrounder(), concurrency=1, breaker=3
        )
        asked = len(stub.requests)
    assert [r.status for r in res] == ["failed"] * 8
    assert all(re.search(says, r.error) for r in res[:3])
    assert all("circuit breaker opened after 3" in r.error for r in res[3:])
    assert asked == (0 if action == "refused" else 3 * per_frame)


@pytest.mark.parametrize(
    ("raises", "transient", "not_asked"),
    [
        (TeacherTimeout("every attempt timed out"), True, BREAKER_OPEN),
        (TeacherServerError("HTTP 503"), True, BREAKER_OPEN),
        (TeacherWaitTooLong("Retry-After: 3600 s"), True, DAY_STOPPED),
        (TeacherRefused("HTTP 401"), False, BREAKER_OPEN),
        (RuntimeError("boom"), False, "RuntimeError"),
    ],
)
def test_a_failure_carries_its_kind_and_whether_asking_later_may_help(
    raises: Exception, transient: bool, not_asked: str
) -> None:
    from vlmvac.teacher import TeacherUnavailable

    class Failing:
        name = "failing"

        def ask(self, frame: Frame) -> TeacherReply:
            raise raises

    res = query_frames(_frames(4), Failing(), SimulatedGrounder(), concurrency=1, breaker=2)
    kind = type(raises).__name__
    assert (res[0].status, res[0].error_kind, res[0].transient) == ("failed", kind, transient)
    assert res[0].error == f"{kind}: {raises}"  # the text users see
    assert res[-1].error_kind == not_asked and res[-1].status == "failed"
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

    [res] = query_frames(_frames(1), Teacher(), Grounder(), concurrency=1)
    assert res.error == "grounding failed: TeacherTimeout: the grounder timed out"
    assert (res.status, res.error_kind, res.transient) == ("failed", GROUNDING, True)
    assert unavailable([res], 1, "run-x day 1") is None  # one failure is not over the limit of 1


def test_deterministic_errors_are_not_retried() -> None:
    from openai_stub import Error, OpenAIStub

    for status in (400, 401, 403, 404, 422):
        sleeps: list[float] = []
        with OpenAIStub(default=Error(status)) as stub:
            with pytest.raises(TeacherError, match=f"HTTP {status}"):
                _vlm(stub, sleeps).ask(_frames(1)[0])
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


# ---------------------------------------------------------------- the reply cache


def test_the_reply_cache_keys_on_the_endpoint_and_never_keeps_garbage(tmp_path: Path) -> None:
    from openai_stub import OpenAIStub, Raw, Reply

    from vlmvac.teacher import CachedTeacher, ReplyCache, TeacherBadReply

    cache = ReplyCache(tmp_path / "cache")
    frame = _frames(1)[0]
    with OpenAIStub([Raw(b"<html>oops</html>"), Raw(b"")], default=Reply(GOOD)) as a:
        teacher = CachedTeacher(_vlm(a), cache)
        for _ in range(2):
            with pytest.raises(TeacherBadReply):
                teacher.ask(frame)
        assert len(cache) == 0
        assert teacher.ask(frame).raw == GOOD and teacher.ask(frame).cached
        assert len(a.requests) == 3
        with OpenAIStub(default=Reply("crumbs, suck, 1, gray carpet")) as b:
            reply = CachedTeacher(_vlm(b), cache).ask(frame)  # same model name, other server
            assert len(b.requests) == 1 and not reply.cached and reply.raw.startswith("crumbs")


# ---------------------------------------------------------------- stored answers


def test_a_huge_raw_answer_is_capped_where_it_is_stored() -> None:
    from vlmvac.pool.rows import RAW_ANSWER_MAX, experience_row, run_keys
    from vlmvac.teacher.query import TeacherResult

    res = TeacherResult("f1", "parse_error", "x" * 2_000_000, error="over the limit")
    row = experience_row(run_keys("r", "replay", 0, 1), res, "ab" * 32, False, None)
    assert (
        len(row["raw_answer"]) <= RAW_ANSWER_MAX + 40 and "2000000 characters" in row["raw_answer"]
    )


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

    frame = _frames(1)[0]
    cache = ReplyCache(tmp_path / "cache")
    with OpenAIStub(default=Reply(GOOD)) as stub:
        vlm = _vlm(stub)
        key = cache_key(frame.image, vlm.prompt_version, vlm.model, vlm.base_url)
        cache.put(key, TeacherReply(f"{GOOD} sk-test", 0.1, model="gpt-4o"))
        reply = CachedTeacher(vlm, cache).ask(frame)
        assert reply.cached and reply.raw == f"{GOOD} [REDACTED]" and not stub.requests


def test_words_that_hold_sk_are_not_masked() -> None:
    from vlmvac.teacher.openai_vlm import redact

    assert redact("desk-drawer, avoid, 1, wooden floor") == "desk-drawer, avoid, 1, wooden floor"
    assert redact("key sk-proj-abcdef123 seen") == "key [REDACTED] seen"
    assert redact("the key is abc123", "abc123") == "the key is [REDACTED]"


# ---------------------------------------------------------------- a box format nobody declared

# Pixels of a 96 x 96 frame, or 0-1000: both readings lie on the frame, as different boxes.
AMBIGUOUS = '{"boxes": [[10, 20, 50, 60]]}'


def _ambiguity_warnings(caplog) -> list[str]:
    return [
        r.getMessage()
        for r in caplog.records
        if r.name == "vlmvac.teacher.vlm_ground" and r.levelno == logging.WARNING
    ]


def test_an_ambiguous_box_answer_is_no_box_and_told_once_per_run(tmp_path: Path, caplog) -> None:
    from openai_stub import OpenAIStub, Reply

    from vlmvac.teacher import OpenAIVLM, ReplyCache, VLMGrounder

    rng = np.random.default_rng(0)
    frames = [Frame(f"f{i}", rng.integers(0, 255, (96, 96, 3), np.uint8), 1) for i in range(3)]
    cache = ReplyCache(tmp_path / "cache")
    caplog.set_level(logging.WARNING, "vlmvac.teacher.vlm_ground")
    with OpenAIStub(default=Reply(GOOD), ground_default=Reply(AMBIGUOUS)) as stub:
        vlm = OpenAIVLM("llava-1.6-7b", base_url=stub.base_url, timeout_s=5.0)  # no family

        def day(run: str, box_format: str = "auto") -> list:
            g = VLMGrounder(vlm, cache, box_format=box_format, run=run)
            return query_frames(frames, vlm, g, concurrency=2)

        first, again = day("run-a"), day("run-a")  # two days of one run
        assert len(stub.ground_requests) == 3  # the second day's answers came from the cache
        for r in first + again:
            assert (r.status, r.error_kind) == ("no_box", "AmbiguousBoxFormat"), r.error
            assert len(r.label.boxes) == 0 and r.label.item == "nails"  # the answer is kept
            assert "ambiguous" in r.error and "pixels and 0-1000" in r.error
            assert "--grounder-box-format" in r.error and AMBIGUOUS in r.error
        [told] = _ambiguity_warnings(caplog)
        assert (
            "--grounder-box-format" in told
            and "llava-1.6-7b" in told
            and "pixels and 0-1000" in told
        )
        assert len(told.splitlines()) == 1 and "qwen2.5-vl" in told and "gemini" in told
        day("run-b")
        assert len(_ambiguity_warnings(caplog)) == 2  # another run is told too
        declared = day("run-c", "pixels")  # the same cached answers, read as declared
        assert len(stub.ground_requests) == 3
    assert {r.status for r in declared} == {"ok"} and len(_ambiguity_warnings(caplog)) == 2
    assert declared[0].label.boxes.tolist() == [[10, 20, 50, 60]]


def test_a_day_of_ambiguous_box_answers_finishes_with_them_ungrounded(
    tmp_path: Path, caplog
) -> None:
    from openai_stub import OpenAIStub, Reply

    from vlmvac.pipeline.day import Day
    from vlmvac.pipeline.runs import day_done

    caplog.set_level(logging.WARNING, "vlmvac.teacher.vlm_ground")
    with OpenAIStub(default=Reply(GOOD), ground_default=Reply(AMBIGUOUS)) as stub:
        cfg = teacher_cfg(
            tmp_path, stub.base_url, grounder="vlm", run_id="ambiguous", teacher_model="llava:13b"
        )
        assert cfg.grounder_box_format == "auto"
        row = Day.run(cfg, 1)
    assert day_done(cfg, 1) and row["failed"] == 0
    exp = Pool(cfg.storage).read("experiences").to_pylist()
    assert exp and {e["status"] for e in exp} == {"no_box"}
    assert all(e["boxes"] == [] and "--grounder-box-format" in e["error"] for e in exp)
    assert row["ungrounded"] == len(exp) and row["train_samples"] == 0
    assert len(_ambiguity_warnings(caplog)) == 1
