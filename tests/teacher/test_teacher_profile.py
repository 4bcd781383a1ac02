"""The simulated teacher's error model: determinism, the oracle, each knob at its rate."""

from __future__ import annotations

import dataclasses
from functools import lru_cache

import numpy as np
import pytest
from teacher_kit import RATE, only, paper_frames

from vlmvac.config import ConfigError, RunConfig
from vlmvac.metrics.detection import box_iou
from vlmvac.pipeline.backends import GROUNDERS, TEACHERS
from vlmvac.sources.world import WORLDS, home_for, make_day
from vlmvac.teacher import (
    AnswerParseError,
    CachedTeacher,
    ReplyCache,
    SimulatedGrounder,
    SimulatedVLM,
    canonical_item,
    parse_answer,
    query_frames,
)
from vlmvac.teacher import profile as prof
from vlmvac.teacher.label import GROUND_THRESHOLD
from vlmvac.teacher.profile import TeacherProfile, make_profile, rates
from vlmvac.teacher.simulated_ground import loose_box, miss_rates
from vlmvac.types import AVOID, Frame, Label


@lru_cache(maxsize=1)
def large_frames() -> tuple:
    home = home_for("robot-0", 0, "large")
    return tuple(make_day(home.world_seed, 1, 200, 64, home))


def faint_frames(n: int) -> list[Frame]:
    """Frames of two nails drawn barely lighter than a plain floor (low contrast)."""
    out = []
    for i in range(n):
        img = np.full((64, 64, 3), 120, np.uint8)
        boxes = np.array([[8, 8, 20, 14], [30, 40, 44, 46]], np.float32)
        for x0, y0, x1, y1 in boxes.astype(int):
            img[y0:y1, x0:x1] = 128
        truth = Label("nails", "avoid", 2, "gray carpet", boxes, np.full(2, AVOID))
        out.append(Frame(f"faint-{i}", img, 1, "gray carpet", truth))
    return out


def kept(found: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """The grounded boxes the label rule keeps (scored at or above the threshold)."""
    boxes, scores = found
    return boxes[scores >= GROUND_THRESHOLD]


def labels(frames, profile, world: str = "paper", error_rate: float = 0.03, seed: int = 0):
    vlm = SimulatedVLM(seed, error_rate, world, profile)
    res = query_frames(list(frames), vlm, SimulatedGrounder(seed, profile=profile), concurrency=1)
    return [(r.raw, r.status, None if r.label is None else r.label.text(), _boxes(r)) for r in res]


def _boxes(r) -> tuple:
    return () if r.label is None else tuple(np.round(r.label.boxes, 4).ravel().tolist())


def test_the_profiles_and_their_knobs() -> None:
    p = make_profile()
    assert p.name == "default" and not p.is_oracle
    assert make_profile("oracle").is_oracle and make_profile("default", 0.0).is_oracle
    for f in dataclasses.fields(TeacherProfile):
        if f.name != "name":
            assert f.metadata["source"], f.name  # every knob says where its default comes from
    assert all(0 < getattr(p, k) <= 1 for k in rates())
    doubled = p.scaled(2.0)
    assert all(getattr(doubled, k) == min(1.0, 2 * getattr(p, k)) for k in rates())
    assert doubled.loose_iou_mean == p.loose_iou_mean  # a shape, not a rate
    with pytest.raises(ValueError, match="unknown teacher profile"):
        make_profile("gpt-4o")
    with pytest.raises(ValueError, match=">= 0"):
        p.scaled(-1)


def test_runs_use_the_default_profile_and_the_oracle_is_an_option(tmp_path) -> None:
    cfg = RunConfig(storage=tmp_path, embedder="tfidf")
    assert (cfg.simulated.profile, cfg.simulated.error_scale) == ("default", 1.0)
    vlm, grounder = TEACHERS["simulated"](cfg), GROUNDERS["simulated"](cfg)
    assert vlm.profile == make_profile() and grounder.profile == make_profile()
    cfg = RunConfig.from_options(storage=tmp_path, teacher_profile="oracle", embedder="tfidf")
    assert TEACHERS["simulated"](cfg).profile.is_oracle
    assert TEACHERS["simulated"](cfg).model == "simulated-vlm"
    half = RunConfig.from_options(storage=tmp_path, teacher_error_scale=0.5, embedder="tfidf")
    assert TEACHERS["simulated"](half).profile == make_profile("default", 0.5)
    with pytest.raises(ConfigError, match="choose from default, paper, oracle"):
        RunConfig.from_options(storage=tmp_path, teacher_profile="perfect")
    with pytest.raises(ConfigError, match=">= 0.0"):
        RunConfig.from_options(storage=tmp_path, teacher_error_scale=-0.5)


def test_answers_are_deterministic_per_seed_and_frame() -> None:
    frames = paper_frames()[:200]
    a = labels(frames, "default")
    assert a == labels(frames, "default")
    assert a == labels(frames[::-1], "default")[::-1]  # order and batch do not matter
    assert a != labels(frames, "default", seed=1)
    g = SimulatedGrounder(0, profile="default")
    f = next(f for f in frames if f.truth.action == "avoid")
    b1, s1 = g.ground(f, f.truth.item, 3)
    b2, s2 = SimulatedGrounder(0, profile="default").ground(f, f.truth.item, 3)
    assert np.array_equal(b1, b2) and np.array_equal(s1, s2)


def test_the_oracle_profile_gives_todays_answers() -> None:
    frames = paper_frames()[:300]
    # the classes' own default is the oracle: what every caller got before the error model
    today = [
        (SimulatedVLM(0).answer(f), SimulatedGrounder(0).ground(f, f.truth.item, 2)) for f in frames
    ]
    for profile in ("oracle", make_profile("default", 0.0)):
        vlm, g = SimulatedVLM(0, profile=profile), SimulatedGrounder(0, profile=profile)
        for f, (raw, (boxes, scores)) in zip(frames, today, strict=True):
            assert vlm.answer(f) == raw
            b, s = g.ground(f, f.truth.item, 2)
            assert np.array_equal(b, boxes) and np.array_equal(s, scores)
    assert labels(frames, "oracle") == labels(frames, make_profile("default", 0.0))


@pytest.mark.parametrize("knob", rates())
def test_each_knob_at_zero_gives_the_oracles_answers(knob: str) -> None:
    frames = paper_frames()[::3]
    oracle = labels(frames, "oracle")
    assert labels(frames, only(knob, 0.0)) == oracle
    # the knob on its own changes something (or has nothing to act on in the paper world)
    # (the paper world's items are all drawn well above the low-contrast line)
    if knob not in ("miss_translucent", "miss_description", "miss_low_contrast"):
        assert labels(frames, only(knob, 1.0)) != oracle, knob


def _fraction(hits: list[bool]) -> float:
    assert len(hits) >= 60, f"only {len(hits)} applicable cases"
    return sum(hits) / len(hits)


def _close(got: float, n: int, rate: float = RATE) -> None:
    tol = max(0.05, 4 * np.sqrt(rate * (1 - rate) / n))
    assert abs(got - rate) <= tol, (got, rate, n)


def _parsed(vlm: SimulatedVLM, f):
    try:
        return parse_answer(vlm.answer(f))
    except AnswerParseError:
        return None


NAMING = {
    # knob: (applies to the frame?, did the error happen?)
    "hallucination": (
        lambda f: f.truth.action == "suck",
        lambda f, p: p.action == "avoid",
    ),
    "confusion": (
        lambda f: bool(prof.look_alikes(f.truth.item, "paper")),
        lambda f, p: canonical_item(p.item) != f.truth.item,
    ),
    "wrong_action": (
        lambda f: f.truth.item in prof.AMBIGUOUS,
        lambda f, p: p.action != f.truth.action,
    ),
    "miscount": (
        lambda f: f.truth.action == "avoid",
        lambda f, p: p.count != f.truth.count,
    ),
    "description": (
        lambda f: f.truth.item != "NONE",
        lambda f, p: canonical_item(p.item) is None,
    ),
    "floor_drift": (lambda f: True, lambda f, p: p.floor != ORACLE_FLOOR[f.frame_id]),
}


class _OracleFloor(dict):
    def __missing__(self, frame_id: str) -> str:
        f = next(f for f in paper_frames() if f.frame_id == frame_id)
        self[frame_id] = parse_answer(SimulatedVLM(0, 0.0).answer(f)).floor
        return self[frame_id]


ORACLE_FLOOR = _OracleFloor()


@pytest.mark.parametrize("knob", [*NAMING, "format_drift"])
def test_each_naming_error_occurs_at_its_rate(knob: str) -> None:
    frames = paper_frames()
    vlm, oracle = SimulatedVLM(0, 0.0, profile=only(knob)), SimulatedVLM(0, 0.0)
    if knob == "format_drift":
        hits = [_parsed(vlm, f) is None for f in frames]
        assert all(_parsed(oracle, f) is not None for f in frames)
        return _close(_fraction(hits), len(hits))
    applies, happened = NAMING[knob]
    hits = []
    for f in frames:
        p = _parsed(vlm, f)
        assert p is not None
        if applies(f):
            hits.append(happened(f, p))
        else:  # nothing to act on: the oracle's answer
            assert vlm.answer(f) == oracle.answer(f), knob
    if knob != "floor_drift":
        assert not any(happened(f, _parsed(oracle, f)) for f in frames if applies(f))
    _close(_fraction(hits), len(hits))


def test_hallucinations_rise_on_busy_floors_and_floor_names_drift_with_pattern_and_light() -> None:
    frames = paper_frames()
    busy = dataclasses.replace(only("hallucination", 0.0), hallucination_busy=RATE)
    vlm = SimulatedVLM(0, 0.0, profile=busy)
    on = [f for f in frames if f.truth.action == "suck"]
    for f in on:  # only the patterned floor (the zigzag carpet) is busy in the paper's world
        said = parse_answer(vlm.answer(f)).action == "avoid"
        assert not said or f.truth.floor == "zigzag carpet"
    hits = [
        parse_answer(vlm.answer(f)).action == "avoid" for f in on if prof.is_busy(f.truth.floor)
    ]
    _close(_fraction(hits), len(hits))
    vlm = SimulatedVLM(0, 0.0, profile=only("floor_drift_pattern"))
    hits = [
        parse_answer(vlm.answer(f)).floor != ORACLE_FLOOR[f.frame_id]
        for f in frames
        if prof.is_busy(f.truth.floor)
    ]
    _close(_fraction(hits), len(hits))
    lit = [f for f in frames if prof.lighting(f.image) != "even"]
    vlm = SimulatedVLM(0, 0.0, profile=only("floor_drift_lighting", 1.0))
    drifted = [parse_answer(vlm.answer(f)).floor != ORACLE_FLOOR[f.frame_id] for f in lit]
    assert lit and sum(drifted) >= 0.9 * len(lit)


def test_free_form_descriptions_use_colour_size_and_position_words_and_still_ground() -> None:
    frames = [f for f in paper_frames() if f.truth.action == "avoid"][:150]
    vlm = SimulatedVLM(0, 0.0, profile=only("description", 1.0))
    g = SimulatedGrounder(0, profile=only("description", 1.0))
    words = set()
    found = 0
    for f in frames:
        p = parse_answer(vlm.answer(f))
        words |= set(p.item.split()) | set(p.floor.split())
        boxes, _ = g.ground(f, p.item, f.truth.count)
        found += bool(len(boxes)) and box_iou(boxes[:1], f.truth.boxes).max() > 0.5
    assert {"small", "shiny", "metal"} <= words and words & {"gray", "silver", "gold", "brown"}
    assert words & {"middle", "edge", "left", "right", "top"}
    assert found > 0.8 * len(frames)  # a description names the item for the grounder


def _found(boxes: np.ndarray, truth_box: np.ndarray) -> bool:
    return bool(len(boxes)) and float(box_iou(boxes, truth_box[None]).max()) >= 0.5


GROUNDING = {
    "miss_base": lambda f, j, box: True,
    "miss_small": lambda f, j, box: prof.size_of(f.truth.item) == "small",
    "miss_thin": lambda f, j, box: prof.is_thin(f.truth.item),
    "miss_busy_floor": lambda f, j, box: prof.is_busy(f.truth.floor),
    "miss_second": lambda f, j, box: j > 0,
    "miss_low_contrast": lambda f, j, box: prof.contrast(f.image, box) < prof.LOW_CONTRAST,
}


@pytest.mark.parametrize("knob", [*GROUNDING, "miss_translucent"])
def test_each_grounding_miss_occurs_at_its_rate(knob: str) -> None:
    frames = large_frames() if knob == "miss_translucent" else paper_frames()
    if knob == "miss_low_contrast":
        frames = faint_frames(300)
    applies = GROUNDING.get(knob, lambda f, j, box: prof.is_translucent(f.truth.item))
    g, oracle = SimulatedGrounder(0, profile=only(knob)), SimulatedGrounder(0)
    hits = []
    for f in frames:
        if f.truth.action != "avoid":
            continue
        got = kept(g.ground(f, f.truth.item, f.truth.count))
        base = kept(oracle.ground(f, f.truth.item, f.truth.count))
        for j, box in enumerate(f.truth.boxes[f.truth.classes == AVOID]):
            if not _found(base, box):
                continue  # the oracle's jitter already lost it
            if applies(f, j, box):
                hits.append(not _found(got, box))
            else:
                assert _found(got, box), (knob, f.frame_id)
    _close(_fraction(hits), len(hits))


def test_loose_boxes_and_extra_boxes_occur_at_their_rates() -> None:
    frames = [f for f in paper_frames() if f.truth.action == "avoid"]
    g, oracle = SimulatedGrounder(0, profile=only("box_loose")), SimulatedGrounder(0)
    hits = []
    for f in frames:
        got, _ = g.ground(f, f.truth.item, f.truth.count)
        base, _ = oracle.ground(f, f.truth.item, f.truth.count)
        hits += [not np.allclose(a, b) for a, b in zip(got, base, strict=True)]
    _close(_fraction(hits), len(hits))
    g = SimulatedGrounder(0, profile=only("extra_box"))
    hits = []
    for f in frames:  # one more box than the truth: the false positive, when drawn, is kept
        got = kept(g.ground(f, f.truth.item, f.truth.count + 1))
        hits.append(len(got) > len(kept(oracle.ground(f, f.truth.item, 9))))
        if hits[-1]:  # never the item's own box: on part of it or on the floor
            assert box_iou(got, f.truth.boxes).max(axis=1).min() < 0.5, f.frame_id
    _close(_fraction(hits), len(hits))


def test_a_loose_box_has_the_drawn_iou() -> None:
    box = np.array([10.0, 20.0, 40.0, 36.0])
    for seed in range(30):
        g = np.random.default_rng(seed)
        target = float(g.uniform(0.2, 0.95))
        got = loose_box(g, box, target)
        assert box_iou(got[None], box[None])[0, 0] == pytest.approx(target, abs=1e-6)


def test_miss_rates_name_what_applies_to_a_box() -> None:
    p = make_profile()
    img = np.full((64, 64, 3), 120, np.uint8)
    box = np.array([10.0, 10.0, 20.0, 20.0])
    assert set(miss_rates(p, "socks", "gray carpet", img, box, 0)) == {
        "miss_base",
        "miss_low_contrast",
    }
    img[12:18, 12:18] = 250
    got = miss_rates(p, "nails", "zigzag carpet", img, box, 1, described=True)
    assert set(got) == {
        "miss_base",
        "miss_small",
        "miss_thin",
        "miss_busy_floor",
        "miss_second",
        "miss_description",
    }
    assert "miss_translucent" in miss_rates(p, "glass bead", "cork floor", img, box, 0)


def test_the_large_world_gets_the_same_error_model() -> None:
    frames = large_frames()
    oracle, default = labels(frames, "oracle", "large"), labels(frames, "default", "large")
    changed = sum(a != b for a, b in zip(oracle, default, strict=True)) / len(frames)
    assert 0.2 < changed < 0.9
    vlm = SimulatedVLM(0, 0.0, "large", only("confusion", 1.0))
    confusable = [f for f in frames if prof.look_alikes(f.truth.item, "large")]
    assert {f.truth.item for f in confusable} - set(WORLDS["paper"].categories)
    for f in confusable:
        said = canonical_item(parse_answer(vlm.answer(f)).item)
        assert said in prof.look_alikes(f.truth.item, "large"), (f.truth.item, said)


def test_the_reply_cache_keys_on_profile_and_scale(tmp_path) -> None:
    f = paper_frames()[0]
    models = {
        SimulatedVLM(0, profile=p, error_scale=s).model
        for p, s in (("oracle", 1.0), ("default", 1.0), ("default", 0.5), ("default", 2.0))
    }
    assert len(models) == 4 and "simulated-vlm" in models
    cache = ReplyCache(tmp_path)
    a = CachedTeacher(SimulatedVLM(0, profile="default"), cache).ask(f)
    b = CachedTeacher(SimulatedVLM(0, profile="default", error_scale=2.0), cache).ask(f)
    c = CachedTeacher(SimulatedVLM(0, profile="default"), cache).ask(f)
    assert not a.cached and not b.cached and c.cached and len(cache) == 2
