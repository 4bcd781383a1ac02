"""The oracle teacher matches tests/fixtures/oracle_golden.json, from before its error model."""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from fixtures.make_oracle_golden import image_sha, truth_sha

from vlmvac.sources.world import make_day
from vlmvac.teacher.label import GROUND_THRESHOLD
from vlmvac.teacher.query import query_frames
from vlmvac.teacher.simulated import SimulatedVLM
from vlmvac.teacher.simulated_ground import SimulatedGrounder
from vlmvac.types import Frame

GOLDEN = json.loads(
    (Path(__file__).parents[1] / "fixtures" / "oracle_golden.json").read_text(encoding="utf-8")
)
HEADER: dict = GOLDEN["header"]
RECORDS: list[dict] = GOLDEN["records"]
DAYS = [tuple(d) for d in HEADER["days"]]
OLD_TRUE_SCORE = 0.3
SHOWN = 5


@cache
def frames_of(seed: int, day: int) -> dict[str, Frame]:
    """The current code's frames of one world day, by frame id."""
    return {f.frame_id: f for f in make_day(seed, day, image_size=HEADER["image_size"])}


def golden_of(seed: int, day: int) -> list[dict]:
    """The golden records of one world day, in schedule order."""
    return [
        r for r in RECORDS if r["seed"] == seed and r["frame_id"].startswith(f"w{seed}-d{day}-")
    ]


def old_true_boxes(rec: dict) -> np.ndarray:
    """The golden boxes the old grounder scored as true ones, best first."""
    keep = [b for b, s in zip(rec["boxes"], rec["scores"]) if s >= OLD_TRUE_SCORE]
    return np.asarray(keep, np.float64).reshape(-1, 4)


def same_boxes(got: np.ndarray, want: np.ndarray) -> bool:
    """Same number of boxes, in the same order, each within 1e-3 px."""
    got = np.asarray(got, np.float64).reshape(-1, 4)
    return got.shape == want.shape and np.allclose(got, want, rtol=0, atol=1e-3)


def check(mismatches: list[str], total: int) -> None:
    """Fail listing the first mismatches when there are any."""
    assert not mismatches, f"{len(mismatches)} of {total} differ, e.g.: " + "; ".join(
        mismatches[:SHOWN]
    )


def test_golden_covers_its_days() -> None:
    assert HEADER["records"] == len(RECORDS) > 0
    assert sum(len(golden_of(s, d)) for s, d in DAYS) == len(RECORDS)
    assert any(r["parsed"] is None for r in RECORDS)
    assert any(r["parsed"] and r["parsed"][1] == "avoid" for r in RECORDS)


@pytest.mark.parametrize("seed, day", DAYS)
def test_frames_are_the_golden_ones(seed: int, day: int) -> None:
    frames, golden = frames_of(seed, day), golden_of(seed, day)
    bad = [
        r["frame_id"]
        for r in golden
        if r["frame_id"] not in frames
        or image_sha(frames[r["frame_id"]]) != r["image_sha"]
        or truth_sha(frames[r["frame_id"]].truth) != r["truth_sha"]
    ]
    check(bad, len(golden))


@pytest.mark.parametrize("seed, day", DAYS)
def test_oracle_answers_match(seed: int, day: int) -> None:
    frames, golden = frames_of(seed, day), golden_of(seed, day)
    vlm = SimulatedVLM(seed, 0.03, "paper", "oracle")
    bad = []
    for r in golden:
        raw = vlm.answer(frames[r["frame_id"]])
        if raw != r["raw"]:
            bad.append(f"{r['frame_id']}: {raw!r} != {r['raw']!r}")
    check(bad, len(golden))


@pytest.mark.parametrize("seed, day", DAYS)
def test_oracle_grounding_matches(seed: int, day: int) -> None:
    """The grounder's boxes at or above the grounding threshold are the old true boxes.

    The golden grounder (the commit the header names) scored true boxes U(0.3, 0.9) and padded
    with filler boxes scored U(0.05, 0.25). The label rule now drops boxes under the grounding
    threshold, and fillers are scored below it, so the oracle's labels are the old true boxes:
    the golden boxes scored at least 0.3.
    """
    frames, golden = frames_of(seed, day), golden_of(seed, day)
    grounder = SimulatedGrounder(seed, 0.05, "oracle")
    avoid = [r for r in golden if r["parsed"] and r["parsed"][1] == "avoid"]
    bad = []
    for r in avoid:
        item, _, count, _ = r["parsed"]
        boxes, scores = grounder.ground(frames[r["frame_id"]], item, count)
        kept = boxes[scores >= GROUND_THRESHOLD]
        want = old_true_boxes(r)
        if not same_boxes(kept, want):
            bad.append(f"{r['frame_id']} {item!r} x{count}: {kept.tolist()} != {want.tolist()}")
    check(bad, len(avoid))


@pytest.mark.parametrize("seed, day", DAYS)
def test_oracle_labels_match(seed: int, day: int) -> None:
    """`query_frames` gives the golden raw text, and for avoid answers the old true boxes."""
    frames, golden = frames_of(seed, day), golden_of(seed, day)
    results = query_frames(
        [frames[r["frame_id"]] for r in golden],
        SimulatedVLM(seed),
        SimulatedGrounder(seed),
        concurrency=1,
    )
    bad = []
    for r, res in zip(golden, results, strict=True):
        fid = r["frame_id"]
        if res.frame_id != fid or res.raw != r["raw"]:
            bad.append(f"{fid}: raw {res.raw!r} != {r['raw']!r}")
            continue
        if r["parsed"] is None:
            if res.status != "parse_error":
                bad.append(f"{fid}: {res.status} for an unparseable answer")
            continue
        label = res.label
        if label is None or [label.item, label.action, label.count, label.floor] != r["parsed"]:
            bad.append(f"{fid}: label {label} for {r['parsed']}")
            continue
        if r["parsed"][1] != "avoid":
            if res.status != "ok":
                bad.append(f"{fid}: {res.status} for a suck answer")
            continue
        want = old_true_boxes(r)
        status = "ok" if len(want) else "no_box"
        if res.status != status:
            bad.append(f"{fid}: {res.status} != {status}")
        elif status == "ok" and not same_boxes(label.boxes, want):
            bad.append(f"{fid}: boxes {label.boxes.tolist()} != {want.tolist()}")
    check(bad, len(golden))
