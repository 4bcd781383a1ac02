"""Teacher package without the network: parser, simulated VLM/grounder, labelling, cache, batches."""

from __future__ import annotations

import contextlib
import threading
import time
from collections import Counter

import numpy as np
import pytest
import torch

from vlmvac.sources.world import WORLDS
from vlmvac.teacher import (
    PROMPT_TEMPLATE,
    PROMPT_VERSION,
    AnswerParseError,
    CachedTeacher,
    ParsedAnswer,
    ReplyCache,
    SimulatedGrounder,
    SimulatedVLM,
    TeacherFailed,
    TeacherReply,
    cache_key,
    canonical_item,
    parse_answer,
    query_frames,
    summarize,
    throttled,
    to_label,
)
from vlmvac.teacher.simulated import canonical_floor
from vlmvac.types import AVOID, SUCK, Frame, Label, full_frame_box

torch.set_num_threads(1)

ROOM_OF = {
    "gray carpet": ("pet feces", "ring", "chair leg", "socks"),
    "wooden floor": ("puzzle piece", "paperclip", "USB drive", "nails"),
    "zigzag carpet": ("lego", "puzzle piece", "ring", "USB drive"),
}


def make_frame(i: int, item: str = "nails", count: int = 2, floor: str = "wooden floor") -> Frame:
    """A 64x64 frame whose truth follows the world's conventions (suck: one full-frame box)."""
    action = WORLDS["paper"].action[item]
    if action == "suck":
        boxes, classes, count = full_frame_box(64, 64), np.array([SUCK]), 1
    else:
        boxes = np.array([[4 + 14 * k, 10, 14 + 14 * k, 22] for k in range(count)], np.float32)
        classes = np.full(count, AVOID)
    img = np.full((64, 64, 3), i % 251, np.uint8)
    return Frame(f"f{i:05d}", img, 1, floor, Label(item, action, count, floor, boxes, classes))


def world_frames(n: int) -> list[Frame]:
    items = list(WORLDS["paper"].item_names)
    out = []
    for i in range(n):
        item = items[i % len(items)]
        floor = next((f for f, its in ROOM_OF.items() if item in its), "gray carpet")
        out.append(make_frame(i, item, 1 + i % 3, floor))
    return out


# ---------------------------------------------------------------- parser

ACCEPT = [
    ("crumbs, suck, 1, gray carpet", ("crumbs", "suck", 1, "gray carpet")),
    ("nail, avoid, 1, wooden floor", ("nail", "avoid", 1, "wooden floor")),
    ("NONE, suck, 1, zigzag carpet", ("NONE", "suck", 1, "zigzag carpet")),
    ("  Nails ,  AVOID , 2 ,  Wooden Floor.  ", ("nails", "avoid", 2, "wooden floor")),
    ("```\nnail, avoid, 1, wooden floor\n```", ("nail", "avoid", 1, "wooden floor")),
    ("```text\nlego, avoid, 3, zigzag carpet\n```", ("lego", "avoid", 3, "zigzag carpet")),
    ("Sure! Here it is: nails, avoid, 2, wooden floor.", ("nails", "avoid", 2, "wooden floor")),
    ("socks, avoid, 2 items, gray rug", ("socks", "avoid", 2, "gray rug")),
    ("ring, avoid, one, grey carpet", ("ring", "avoid", 1, "grey carpet")),
    ("paper clips, avoid, three pieces, hardwood", ("paper clips", "avoid", 3, "hardwood")),
    ('"USB drive, avoid, 1, wood floor"', ("usb drive", "avoid", 1, "wood floor")),
    ("“lego brick, avoid, 2, patterned carpet”", ("lego brick", "avoid", 2, "patterned carpet")),
    ("nothing, suck, 1, gray carpet", ("NONE", "suck", 1, "gray carpet")),
    ("No item, suck, none, zigzag carpet", ("NONE", "suck", 0, "zigzag carpet")),
    ("clean floor, suck, 1, wooden floor", ("NONE", "suck", 1, "wooden floor")),
    ("**dog poop, avoid, 1, gray carpet**", ("dog poop", "avoid", 1, "gray carpet")),
    ("Answer: a ring, avoid, 1, gray carpet", ("ring", "avoid", 1, "gray carpet")),
    ("nails, avoid, 2, wooden floor. Be careful!", ("nails", "avoid", 2, "wooden floor")),
    (
        "item: ring, action: avoid, count: 1, floor: gray carpet",
        ("ring", "avoid", 1, "gray carpet"),
    ),
    ("nails; avoid; 2; wood", ("nails", "avoid", 2, "wood")),
    ("screws, avoid, about 4, wood floor", ("screws", "avoid", 4, "wood floor")),
    (
        "crumbs, suck, 1, blue and orange chevron carpet, near the wall",
        ("crumbs", "suck", 1, "blue and orange chevron carpet, near the wall"),
    ),
    ("I see:\ncrumbs, suck, 1, gray carpet", ("crumbs", "suck", 1, "gray carpet")),
]

REJECT = [
    ("", "empty"),
    ("   \n ", "empty"),
    ("I'm sorry, I can't help with that.", "4 comma-separated"),
    ("crumbs, vacuum, 1, gray carpet", "action must be 'avoid' or 'suck'"),
    ("crumbs, suck, gray carpet", "missing count"),
    ("crumbs, suck, 1", "missing floor"),
    ("crumbs, suck", "missing count and floor"),
    ("crumbs, suck, many, gray carpet", "count must be a number"),
    ("crumbs suck 1 gray carpet", "4 comma-separated"),
    (", suck, 1, gray carpet", "empty item"),
    ("crumbs, suck, 1, ", "empty floor"),
    ("crumbs, suck, 500, gray carpet", "implausible count"),
    ("The image shows a wooden floor with some objects on it, avoid, 2, wood", "sentence"),
    ("```\n```", "no text"),
]


@pytest.mark.parametrize(("text", "want"), ACCEPT)
def test_parser_accepts_what_real_models_send(text: str, want: tuple) -> None:
    assert parse_answer(text) == ParsedAnswer(*want)


@pytest.mark.parametrize(("text", "why"), REJECT)
def test_parser_rejects_with_a_clear_message(text: str, why: str) -> None:
    with pytest.raises(AnswerParseError) as info:
        parse_answer(text)
    assert why in info.value.message
    assert info.value.raw == text
    assert why in str(info.value)


def test_parsed_answer_round_trips_through_text() -> None:
    p = parse_answer("Sure! Here it is: Nails, AVOID, two, Wooden Floor.")
    assert p.text() == "nails, avoid, 2, wooden floor"
    assert parse_answer(p.text()) == p


def test_prompt_is_versioned_and_carries_the_papers_examples() -> None:
    assert PROMPT_VERSION == "vlmvac-v1"
    for example in (
        "crumbs, suck, 1, gray carpet",
        "nail, avoid, 1, wooden floor",
        "NONE, suck, 1, zigzag carpet",
    ):
        assert example in PROMPT_TEMPLATE
    assert "item on the floor, avoid/suck, number of items, floor description" in PROMPT_TEMPLATE


# ---------------------------------------------------------------- simulated VLM


def test_simulated_vlm_is_deterministic_per_seed_and_frame() -> None:
    frames = world_frames(60)
    a = [SimulatedVLM(seed=3).ask(f).raw for f in frames]
    assert a == [SimulatedVLM(seed=3).ask(f).raw for f in reversed(frames)][::-1]
    assert a != [SimulatedVLM(seed=4).ask(f).raw for f in frames]
    reply = SimulatedVLM().ask(frames[0])
    assert reply.latency_s < 0.01 and reply.prompt_version == PROMPT_VERSION and reply.model


def test_simulated_vlm_without_errors_always_parses_back_to_the_truth() -> None:
    vlm = SimulatedVLM(seed=1, error_rate=0.0)
    said: dict[str, set[str]] = {}
    floors: set[str] = set()
    raws = set()
    for f in world_frames(600):
        raw = vlm.ask(f).raw
        raws.add(raw)
        p = parse_answer(raw)
        assert canonical_item(p.item) == f.truth.item, raw
        assert (p.action, p.count) == (f.truth.action, f.truth.count), raw
        assert canonical_floor(p.floor) == f.truth.floor, raw
        said.setdefault(f.truth.item, set()).add(p.item)
        floors.add(p.floor)
    # every category is named in more than one way, and formatting varies too
    assert said.pop("NONE") == {"NONE"}  # "nothing"/"none" normalise to NONE
    assert any(r.lower().startswith("nothing,") for r in raws)
    assert all(len(names) >= 2 for names in said.values()), said
    assert {"screws", "nails", "nail"} <= said["nails"]
    assert {"dog poop", "pet waste"} <= said["pet feces"]
    assert {"hardwood", "grey carpet", "blue and orange chevron carpet"} <= floors
    assert any("```" in r for r in raws) and any(r.startswith("Sure!") for r in raws)


def test_simulated_vlm_error_rate_is_roughly_honoured() -> None:
    frames = world_frames(3000)
    vlm = SimulatedVLM(seed=0, error_rate=0.1)
    outcome: Counter[str] = Counter()
    for f in frames:
        try:
            p = parse_answer(vlm.ask(f).raw)
        except AnswerParseError:
            outcome["garbage"] += 1
            continue
        same = canonical_item(p.item) == f.truth.item and p.action == f.truth.action
        outcome["right" if same and p.count == f.truth.count else "wrong"] += 1
    assert 0.07 < outcome["wrong"] / len(frames) < 0.13, outcome
    assert 0.01 < outcome["garbage"] / len(frames) < 0.03, outcome
    clean = [SimulatedVLM(error_rate=0.0).ask(f).raw for f in frames[:300]]
    assert all(parse_answer(r) for r in clean)


def test_simulated_teacher_needs_ground_truth() -> None:
    frame = Frame("real-1", np.zeros((8, 8, 3), np.uint8), 1)
    with pytest.raises(ValueError, match="ground truth"):
        SimulatedVLM().ask(frame)
    with pytest.raises(ValueError, match="ground truth"):
        SimulatedGrounder().ground(frame, "nails", 1)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    lt, rb = np.maximum(a[:2], b[:2]), np.minimum(a[2:], b[2:])
    inter = float(np.prod(np.clip(rb - lt, 0, None)))
    union = float(np.prod(a[2:] - a[:2]) + np.prod(b[2:] - b[:2])) - inter
    return inter / union


def test_simulated_grounder_jitters_truth_boxes_for_the_right_item() -> None:
    g = SimulatedGrounder(seed=0, jitter=0.05)
    f = make_frame(1, "nails", 3)
    boxes, scores = g.ground(f, "screws", 3)  # a synonym of the truth item
    assert boxes.dtype == np.float32 and boxes.shape == (3, 4) and scores.shape == (3,)
    assert np.all(np.diff(scores) <= 0) and np.all((scores >= 0.3) & (scores <= 0.9))
    for b in boxes:  # each box matches some truth box well, but not exactly
        assert max(_iou(b, t) for t in f.truth.boxes) > 0.6
    assert not np.allclose(np.sort(boxes, 0), np.sort(f.truth.boxes, 0))
    again = g.ground(f, "screws", 3)
    assert np.array_equal(again[0], boxes) and np.array_equal(again[1], scores)
    # count larger than the truth: the extra boxes are a real grounder's low-scored junk
    boxes5, scores5 = g.ground(f, "nails", 5)
    assert len(boxes5) == 5 and np.all(scores5[3:] < 0.3)
    assert np.all(boxes5 >= 0) and np.all(boxes5[:, [0, 2]] <= 64)


def test_simulated_grounder_gives_junk_or_nothing_for_a_wrong_item() -> None:
    g = SimulatedGrounder()
    n_empty = 0
    for i in range(40):
        f = make_frame(i, "nails", 2)
        boxes, scores = g.ground(f, "lego", 2)
        n_empty += len(boxes) == 0
        assert np.all(scores < 0.3)
    assert 5 < n_empty < 35
    assert len(g.ground(make_frame(0, "NONE"), "NONE", 1)[0]) == 0


# ---------------------------------------------------------------- labels


def test_suck_answers_get_one_full_frame_suck_box() -> None:
    p = ParsedAnswer("crumbs", "suck", 3, "gray carpet")
    lab = to_label(p, np.array([[1, 2, 3, 4]], np.float32), (48, 64))
    assert np.array_equal(lab.boxes, full_frame_box(48, 64)) and lab.classes.tolist() == [SUCK]
    assert (lab.item, lab.action, lab.count, lab.floor) == ("crumbs", "suck", 3, "gray carpet")


def test_avoid_answers_get_the_top_n_grounded_boxes() -> None:
    p = ParsedAnswer("nails", "avoid", 2, "wooden floor")
    boxes = np.array([[0, 0, 5, 5], [10, 10, 20, 20], [30, 30, 90, 40], [1, 1, 2, 2]], np.float32)
    scores = np.array([0.2, 0.9, 0.5, 0.1], np.float32)
    lab = to_label(p, boxes, (48, 64), scores)
    assert lab.boxes.tolist() == [[10, 10, 20, 20], [30, 30, 64, 40]]  # clipped to the image
    assert lab.classes.tolist() == [AVOID, AVOID] and lab.boxes.dtype == np.float32
    assert len(to_label(p, boxes, (48, 64)).boxes) == 2
    zero = to_label(ParsedAnswer("nails", "avoid", 0, "wood"), boxes, (48, 64), scores)
    assert len(zero.boxes) == 1  # a named item is at least one
    none = to_label(p, None, (48, 64))
    assert none.boxes.shape == (0, 4) and none.classes.shape == (0,)


# ---------------------------------------------------------------- cache


def test_reply_cache_round_trip_is_atomic_and_survives_corruption(tmp_path) -> None:
    cache = ReplyCache(tmp_path)
    img = np.zeros((8, 8, 3), np.uint8)
    key = cache_key(img, PROMPT_VERSION, "gpt-4o")
    assert cache.get(key) is None
    reply = TeacherReply("nails, avoid, 2, wood", 0.5, 100, 7, False, "gpt-4o", PROMPT_VERSION)
    cache.put(key, reply)
    assert cache.get(key) == reply and len(cache) == 1
    assert not list(tmp_path.rglob(".tmp-*"))
    assert key != cache_key(img, "other-version", "gpt-4o") != cache_key(img, PROMPT_VERSION, "x")
    img2 = img.copy()
    img2[0, 0, 0] = 1
    assert key != cache_key(img2, PROMPT_VERSION, "gpt-4o")
    cache.path(key).write_text("{not json")
    assert cache.get(key) is None
    with pytest.raises(ValueError):
        cache.path("../../etc/passwd")


class CountingTeacher:
    """Answers like SimulatedVLM, counting calls and concurrent calls."""

    name = "counting"
    model = "counting-model"
    prompt_version = PROMPT_VERSION

    def __init__(self, delay_s: float = 0.0, fail_ids: tuple[str, ...] = ()):
        self.inner = SimulatedVLM(error_rate=0.0)
        self.delay_s, self.fail_ids = delay_s, fail_ids
        self.calls = self.active = self.max_active = 0
        self.lock = threading.Lock()

    def ask(self, frame: Frame) -> TeacherReply:
        with self.lock:
            self.calls += 1
            self.active += 1
            self.max_active = max(self.max_active, self.active)
        try:
            time.sleep(self.delay_s)
            if frame.frame_id in self.fail_ids:
                raise TeacherFailed("HTTP 503 after 5 attempts")
            r = self.inner.ask(frame)
            r.prompt_tokens, r.completion_tokens = 100, 8
            return r
        finally:
            with self.lock:
                self.active -= 1


def test_cached_teacher_asks_each_frame_once(tmp_path) -> None:
    frames = world_frames(6)
    inner = CountingTeacher()
    teacher = CachedTeacher(inner, ReplyCache(tmp_path))
    first = query_frames(frames, teacher, SimulatedGrounder())
    assert inner.calls == 6 and not any(r.cached for r in first)
    second = query_frames(frames, teacher, SimulatedGrounder())
    assert inner.calls == 6 and all(r.cached for r in second)
    assert [r.raw for r in first] == [r.raw for r in second]
    assert summarize(second)["prompt_tokens"] == 0 and summarize(first)["prompt_tokens"] == 600


def test_a_throttle_holds_each_request_but_never_a_cache_hit(tmp_path) -> None:
    held, inner = [], CountingTeacher()

    @contextlib.contextmanager
    def slot():
        held.append(inner.calls)  # entered before the request it holds
        yield

    frames = world_frames(5)
    teacher = throttled(CachedTeacher(inner, ReplyCache(tmp_path)), slot)
    assert query_frames(frames, teacher, SimulatedGrounder(), concurrency=1)
    assert held == [0, 1, 2, 3, 4]
    second = query_frames(frames, teacher, SimulatedGrounder())
    assert all(r.cached for r in second) and len(held) == 5  # hits take no slot
    plain = CountingTeacher()
    assert throttled(plain, None) is plain
    query_frames(frames[:2], throttled(plain, slot), SimulatedGrounder(), concurrency=1)
    assert len(held) == 7 and throttled(plain, slot).model == "counting-model"


# ---------------------------------------------------------------- query_frames


def test_query_frames_budget_order_and_concurrency() -> None:
    frames = world_frames(12)
    teacher = CountingTeacher(delay_s=0.02)
    res = query_frames(frames, teacher, SimulatedGrounder(), max_queries=9, concurrency=3)
    assert [r.frame_id for r in res] == [f.frame_id for f in frames]
    assert [r.status for r in res] == ["ok"] * 9 + ["deferred"] * 3
    assert teacher.calls == 9 and 1 < teacher.max_active <= 3
    assert all(r.label is None and r.raw == "" for r in res[9:])
    for f, r in zip(frames[:9], res[:9], strict=True):
        assert r.label.action == f.truth.action and r.model == "simulated-vlm"
        if r.label.action == "suck":
            assert r.label.boxes.tolist() == full_frame_box(64, 64).tolist()
        else:
            assert 1 <= len(r.label.boxes) <= r.label.count
    assert [r.status for r in query_frames(frames, teacher, SimulatedGrounder(), 0)] == [
        "deferred"
    ] * 12


def test_query_frames_records_garbage_and_failures_without_raising() -> None:
    class Garbage:
        name = "garbage"

        def ask(self, frame: Frame) -> TeacherReply:
            if frame.frame_id.endswith("1"):
                raise RuntimeError("boom")
            return TeacherReply("lorem ipsum dolor", 0.1, 5, 3, model="g")

    class BrokenGrounder:
        def ground(self, frame, item, count):
            raise RuntimeError("no weights")

    frames = world_frames(3)
    res = query_frames(frames, Garbage(), SimulatedGrounder(), concurrency=2)
    assert [r.status for r in res] == ["parse_error", "failed", "parse_error"]
    assert res[0].raw == "lorem ipsum dolor" and "4 comma-separated" in res[0].error_text
    assert "RuntimeError: boom" in res[1].error_text and res[0].prompt_tokens == 5
    teacher = CountingTeacher(fail_ids=(frames[0].frame_id,))
    nails = [make_frame(7, "nails", 2), *frames[:1]]
    res = query_frames(nails, teacher, BrokenGrounder())
    assert res[0].status == "failed" and "grounding failed" in res[0].error_text
    assert res[1].status == "failed" and "TeacherFailed" in res[1].error_text
    assert summarize(res)["failed"] == 2


def test_query_frames_shows_progress(capsys) -> None:
    query_frames(world_frames(3), SimulatedVLM(), SimulatedGrounder(), progress=True)
    err = capsys.readouterr().err  # the bar is drawn, then cleared (leave=False): no lines left
    assert "teacher:" in err and "/3" in err


def test_a_results_status_is_a_type_that_knows_what_was_asked():
    from vlmvac.teacher.base import Status, TeacherResult

    r = TeacherResult("f", "no_box")
    assert r.status is Status.NO_BOX and r.status == "no_box" and str(r.status) == "no_box"
    assert {s for s in Status if s.asked} == {Status.OK, Status.PARSE_ERROR, Status.NO_BOX}
    with pytest.raises(ValueError):
        TeacherResult("f", "okay")
    failed = TeacherResult("f", Status.OK).failed_with(TimeoutError("late"))
    assert failed.status is Status.FAILED and failed.error_text == "TimeoutError: late"
