"""One label rule for every grounder: a box scored under the grounding threshold never becomes a
label; systematic teacher errors repeat for one item on one floor and not across items."""

from __future__ import annotations

import dataclasses
from collections import defaultdict

import numpy as np
import pytest
from openai_stub import OpenAIStub, Reply
from owl_tiny import frame as owl_frame
from owl_tiny import tiny_owl
from teacher_kit import only, paper_frames, vlm_grounder

from vlmvac.config import ConfigError, RunConfig
from vlmvac.metrics.detection import box_iou
from vlmvac.teacher import (
    ParsedAnswer,
    SimulatedGrounder,
    SimulatedVLM,
    parse_answer,
    query_frames,
    to_label,
)
from vlmvac.teacher.label import GROUND_THRESHOLD, keep_boxes
from vlmvac.teacher.owlvit import OwlViTGrounder
from vlmvac.teacher.profile import make_profile
from vlmvac.types import Frame

NAILS = ParsedAnswer("nails", "avoid", 3, "wooden floor")


class Recorder:
    """A grounder that remembers every (boxes, scores) it returned, per frame."""

    def __init__(self, inner) -> None:
        self.inner, self.seen = inner, {}
        self.concurrent = getattr(inner, "concurrent", False)

    def ground(self, frame: Frame, item: str, count: int):
        out = self.inner.ground(frame, item, count)
        self.seen[frame.frame_id] = out
        return out


def assert_labels_keep_only_boxes_over(results, rec: Recorder, threshold: float) -> int:
    """Every label box is one the grounder scored >= threshold; returns how many were dropped."""
    dropped = 0
    for r in results:
        if r.frame_id not in rec.seen or r.label is None:
            continue
        boxes, scores = rec.seen[r.frame_id]
        over = boxes[scores >= threshold]
        for b in r.label.boxes:
            assert len(over) and np.abs(over - b).max(axis=1).min() < 1e-3, r.frame_id
        dropped += int((scores < threshold).sum())
        if not len(over) and r.label.action == "avoid":
            assert r.status == "no_box" and len(r.label.boxes) == 0
    return dropped


def test_the_rule_keeps_boxes_at_or_over_the_threshold_best_first_at_most_count() -> None:
    boxes = np.array([[0, 0, 5, 5], [10, 10, 20, 20], [30, 30, 90, 40], [1, 1, 2, 2]], np.float32)
    scores = np.array([0.2, 0.9, 0.5, 0.05], np.float32)
    lab = to_label(NAILS, boxes, (48, 64), scores)
    assert lab.boxes.tolist() == [[10, 10, 20, 20], [30, 30, 64, 40], [0, 0, 5, 5]]
    assert len(to_label(NAILS, boxes, (48, 64), scores, threshold=0.5).boxes) == 2
    assert len(to_label(NAILS, boxes, (48, 64), scores, threshold=0.95).boxes) == 0
    assert to_label(NAILS, boxes, (48, 64), scores, threshold=0.1).boxes.shape == (3, 4)
    # boxes without scores are asserted (the VLM grounder's): they pass any threshold
    assert len(to_label(NAILS, boxes, (48, 64), None, threshold=1.0).boxes) == 3
    kept, s = keep_boxes(boxes, scores, (48, 64), 9, 0.1)
    assert s.tolist() == pytest.approx([0.9, 0.5, 0.2]) and len(kept) == 3
    assert GROUND_THRESHOLD == RunConfig().grounding_threshold == 0.1
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ConfigError, match="grounding_threshold"):
            RunConfig(grounding_threshold=bad)


def test_simulated_grounder_sub_threshold_boxes_never_become_labels() -> None:
    frames = list(paper_frames()[:300])
    profile = make_profile("default")
    rec = Recorder(SimulatedGrounder(0, profile=profile))
    res = query_frames(frames, SimulatedVLM(0, 0.03, profile=profile), rec, concurrency=1)
    dropped = assert_labels_keep_only_boxes_over(res, rec, GROUND_THRESHOLD)
    assert dropped > 50  # misses and background proposals are there, and dropped
    assert any(r.status == "no_box" for r in res)
    rec = Recorder(SimulatedGrounder(0, profile=profile))
    res = query_frames(frames, SimulatedVLM(0, 0.03, profile=profile), rec, threshold=0.5)
    assert_labels_keep_only_boxes_over(res, rec, 0.5)


def test_owlvit_sub_threshold_boxes_never_become_labels(tmp_path) -> None:
    g = OwlViTGrounder(tiny_owl(tmp_path, "owlvit"))
    f = owl_frame()
    _, scores = g.ground(f, "nails", 16)
    cut = float(np.median(scores))  # half the tiny model's proposals are under it
    rec = Recorder(g)
    [r] = query_frames([f], SimulatedVLM(error_rate=0.0), rec, threshold=cut)
    assert_labels_keep_only_boxes_over([r], rec, cut)
    [r] = query_frames([f], SimulatedVLM(error_rate=0.0), g, threshold=float(scores.max()) + 1e-3)
    assert r.status == "no_box" and len(r.label.boxes) == 0


def test_the_vlm_grounders_boxes_are_asserted_and_pass_the_rule() -> None:
    reply = Reply('{"boxes": [[10, 20, 50, 60], [100, 10, 150, 90]]}')
    with OpenAIStub(ground=[reply]) as stub:
        f = Frame("p0", np.zeros((100, 200, 3), np.uint8), 1, "room", None)
        boxes, scores = vlm_grounder(stub).ground(f, "nail", 2)
    assert scores.tolist() == [1.0, 1.0]
    lab = to_label(ParsedAnswer("nail", "avoid", 2, "floor"), boxes, (100, 200), scores, 0.99)
    assert lab.boxes.tolist() == [[10, 20, 50, 60], [100, 10, 150, 90]]


def test_a_missed_item_is_a_sub_threshold_proposal_and_a_false_positive_sits_on_something() -> None:
    avoid = [f for f in paper_frames() if f.truth.action == "avoid"][:200]
    g = SimulatedGrounder(0, profile=only("miss_base", 1.0))
    for f in avoid[:30]:
        boxes, scores = g.ground(f, f.truth.item, 9)  # every proposal
        assert (scores < GROUND_THRESHOLD).all()  # ranked, unsure: no label
        assert (box_iou(boxes, f.truth.boxes).max(axis=0) > 0.5).all()  # each item, under it
    g = SimulatedGrounder(0, profile=only("extra_box", 1.0))
    ranks = []
    for f in avoid:
        boxes, scores = g.ground(f, f.truth.item, f.truth.count + 1)
        iou = box_iou(boxes, f.truth.boxes).max(axis=1)
        fp = (iou < 0.5) & (scores >= GROUND_THRESHOLD)
        assert fp.sum() == 1 and 0.1 <= scores[fp][0] <= 0.5
        ranks.append(int(np.flatnonzero(fp)[0]) == 0)
    assert 0.0 < np.mean(ranks) < 0.2  # it outranks the true box now and then, not mostly


def _outcomes(profile, knob_of) -> dict[tuple[str, str], list[bool]]:
    """Per (true item, floor): whether each frame's answer shows the error `knob_of` tests."""
    vlm = SimulatedVLM(0, 0.0, profile=profile)
    out: dict[tuple[str, str], list[bool]] = defaultdict(list)
    for f in paper_frames():
        out[(f.truth.item, f.truth.floor)].append(knob_of(f, parse_answer(vlm.answer(f))))
    return out


def test_systematic_errors_repeat_across_one_items_frames_and_not_across_items() -> None:
    def miscounted(f, p) -> bool:
        return f.truth.action == "avoid" and p.count != f.truth.count

    # consistency 1: one draw per (item, floor) group, shared by every frame of it
    tied = _outcomes(only("miscount", 0.5, consistency=1.0), miscounted)
    avoid = {k: v for k, v in tied.items() if k[0] in {"nails", "ring", "lego", "socks"}}
    assert all(len(set(v)) == 1 for v in avoid.values())  # all or none within a group
    assert len({v[0] for v in avoid.values()}) == 2  # some groups err, some do not
    # consistency 0: independent per frame, so every group is mixed
    free = _outcomes(only("miscount", 0.5, consistency=0.0), miscounted)
    assert all(0 < sum(free[k]) < len(free[k]) for k in avoid)
    # the same wrong name, frame after frame, under a tied confusion
    named = _outcomes(only("confusion", 1.0, consistency=1.0), lambda f, p: p.item)
    assert len(set(named[("nails", "wooden floor")])) <= 3  # the synonym table's wordings
    shared = dataclasses.replace(make_profile("default"), name="t")
    assert shared.consistency == 0.5  # the documented default


def test_a_tied_share_keeps_each_knobs_rate() -> None:
    def hallucinated(f, p) -> bool:
        return p.action == "avoid"

    rates = []
    for c in (0.0, 0.5):
        out = _outcomes(only("hallucination", 0.25, consistency=c), hallucinated)
        suck = [x for k, v in out.items() if k[0] in {"crumbs", "sprinkles", "NONE"} for x in v]
        rates.append(np.mean(suck))
    assert abs(rates[0] - 0.25) < 0.06
    # tied draws are few (one per group), so the marginal rate is 0.25 only in expectation
    assert 0.25 * 0.5 - 0.06 <= rates[1] <= 0.25 * 0.5 + 0.5 + 0.06


def test_the_paper_profile_lands_in_the_papers_purity_band_on_seed_0() -> None:
    from vlmvac.analysis.cluster_eval import run_cluster_eval

    paper = make_profile("paper")
    default = make_profile("default")
    assert paper.name == "paper" and paper.miss_base == default.miss_base  # grounding kept
    assert paper.confusion == pytest.approx(default.confusion * 0.15)
    r = run_cluster_eval(seed=0, features=["language"], teacher_profile="paper")
    assert abs(r["features"]["language"]["purity"] - 0.9311) <= 0.01  # the paper's 93.11%
