"""A teacher that lies (issue 11): oversized replies, reasoning text, box numbers past float range,
parse errors fixed from the cache, the reply cache's keys, stored answers capped, box formats
nobody declared."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from fixtures.faults import GOOD
from teacher_kit import noise_frames, stub_vlm
from tiny import teacher_cfg

from vlmvac.pool import (
    Pool,
)
from vlmvac.teacher import AnswerParseError, SimulatedGrounder, parse_answer
from vlmvac.teacher.base import (
    TeacherReply,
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
    assert res.status == "parse_error" and res.label is None and "limit" in res.error_text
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

    frames = noise_frames(2)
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

    cache, frame = ReplyCache(tmp_path / "cache"), noise_frames(1)[0]
    with OpenAIStub([Reply("one"), Reply("two")], default=Reply("three")) as stub:
        fussy = CachedTeacher(stub_vlm(stub), cache, usable=lambda r: r.raw != "one")
        assert fussy.ask(frame).raw == "one"  # a fresh reply is returned (and kept) as is
        assert fussy.ask(frame).raw == "two" and len(stub.requests) == 2  # the kept one re-asked
        hit = fussy.ask(frame)
        assert hit.raw == "two" and hit.cached and len(stub.requests) == 2
        assert (
            CachedTeacher(stub_vlm(stub), cache).ask(frame).raw == "two"
        )  # the new one replaced it


# ---------------------------------------------------------------- the reply cache


def test_the_reply_cache_keys_on_the_endpoint_and_never_keeps_garbage(tmp_path: Path) -> None:
    from openai_stub import OpenAIStub, Raw, Reply

    from vlmvac.teacher import CachedTeacher, ReplyCache, TeacherBadReply

    cache = ReplyCache(tmp_path / "cache")
    frame = noise_frames(1)[0]
    with OpenAIStub([Raw(b"<html>oops</html>"), Raw(b"")], default=Reply(GOOD)) as a:
        teacher = CachedTeacher(stub_vlm(a), cache)
        for _ in range(2):
            with pytest.raises(TeacherBadReply):
                teacher.ask(frame)
        assert len(cache) == 0
        assert teacher.ask(frame).raw == GOOD and teacher.ask(frame).cached
        assert len(a.requests) == 3
        with OpenAIStub(default=Reply("crumbs, suck, 1, gray carpet")) as b:
            reply = CachedTeacher(stub_vlm(b), cache).ask(frame)  # same model name, other server
            assert len(b.requests) == 1 and not reply.cached and reply.raw.startswith("crumbs")


# ---------------------------------------------------------------- stored answers


def test_a_huge_raw_answer_is_capped_where_it_is_stored() -> None:
    from vlmvac.pool.rows import RAW_ANSWER_MAX, experience_row, run_keys
    from vlmvac.teacher.query import TeacherResult

    res = TeacherResult("f1", "parse_error", "x" * 2_000_000, error=AnswerParseError("over"))
    row = experience_row(run_keys("r", "replay", 0, 1), res, "ab" * 32, False, None)
    assert (
        len(row["raw_answer"]) <= RAW_ANSWER_MAX + 40 and "2000000 characters" in row["raw_answer"]
    )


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

    from vlmvac.teacher import AmbiguousBoxFormat, OpenAIVLM, ReplyCache, VLMGrounder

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
            assert r.status == "no_box" and isinstance(r.error, AmbiguousBoxFormat), r.error_text
            assert len(r.label.boxes) == 0 and r.label.item == "nails"  # the answer is kept
            assert "ambiguous" in r.error_text and "pixels and 0-1000" in r.error_text
            assert "--grounder-box-format" in r.error_text and AMBIGUOUS in r.error_text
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
        assert cfg.grounding.box_format == "auto"
        row = Day.run(cfg, 1)
    assert day_done(cfg, 1) and row["failed"] == 0
    exp = Pool(cfg.storage).read("experiences").to_pylist()
    assert exp and {e["status"] for e in exp} == {"no_box"}
    assert all(e["boxes"] == [] and "--grounder-box-format" in e["error"] for e in exp)
    assert row["ungrounded"] == len(exp) and row["train_samples"] == 0
    assert len(_ambiguity_warnings(caplog)) == 1
