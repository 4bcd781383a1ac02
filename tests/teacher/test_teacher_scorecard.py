"""The teacher's scorecard on a hand-made day, and its columns in daily_metrics."""

from __future__ import annotations

import numpy as np
import pytest

from vlmvac.metrics.teacher import COLUMNS, empty_columns, teacher_scorecard
from vlmvac.pool.schema import DAILY_METRICS
from vlmvac.types import AVOID, SUCK, Label, full_frame_box


def avoid(item: str, *boxes, floor: str = "wood") -> Label:
    b = np.array(boxes, np.float32).reshape(-1, 4)
    return Label(item, "avoid", len(b), floor, b, np.full(len(b), AVOID))


def suck(item: str) -> Label:
    return Label(item, "suck", 1, "wood", full_frame_box(64, 64), np.array([SUCK]))


def test_scorecard_of_a_hand_made_day() -> None:
    truths = [
        avoid("nails", [0, 0, 10, 10], [20, 20, 30, 30]),  # 1: one found exactly, one missed
        avoid("nails", [0, 0, 10, 10]),  # 2: a loose box (IoU 0.25): FP + FN
        avoid("nails", [40, 40, 50, 50]),  # 3: named "screws", found exactly
        suck("NONE"),  # 4: a clean floor, an item hallucinated there (a junk box)
        suck("crumbs"),  # 5: right
        avoid("ring", [5, 5, 15, 15]),  # 6: the answer did not parse: FN
        None,  # 7: a frame without truth is not scored
    ]
    answers = [
        avoid("nails", [0, 0, 10, 10]),
        avoid("nails", [0, 0, 20, 20]),
        avoid("screws", [40, 40, 50, 50]),
        avoid("paperclip", [1, 1, 9, 9]),
        suck("crumbs"),
        None,
        avoid("ring", [0, 0, 5, 5]),
    ]
    sc = teacher_scorecard(answers, truths)
    # tp: frames 1, 3, 5 = 3; fp: frame 2, frame 4 = 2; fn: 1 + 1 + 1 (frame 4's truth is a
    # full-frame suck box the avoid answer misses) + 1 (frame 6) = 4
    assert (sc.precision, sc.recall) == pytest.approx((3 / 5, 3 / 7))
    assert sc.f1 == pytest.approx(2 * (3 / 5) * (3 / 7) / (3 / 5 + 3 / 7))
    assert sc.answers == 6
    # avoid box IoUs paired with truth: 1.0 (frame 1), 0.25 (frame 2), 1.0 (frame 3)
    assert sc.box_iou == pytest.approx(1.0)
    # nails named "nails" twice and "screws" once: 1 of 5 parsed answers off its category's mode
    assert sc.naming_inconsistency == pytest.approx(1 / 5)
    # of the 2 answers on frames with nothing to avoid, one names an item to avoid
    assert sc.hallucination == pytest.approx(1 / 2)
    assert set(sc.columns()) == set(COLUMNS)
    assert sc.columns()["teacher_f1"] == sc.f1


def test_box_iou_median_of_loose_boxes() -> None:
    truths = [avoid("lego", [0, 0, 10, 10]) for _ in range(3)]
    answers = [avoid("lego", b) for b in ([0, 0, 10, 10], [0, 0, 10, 20], [0, 0, 20, 20])]
    assert teacher_scorecard(answers, truths).box_iou == pytest.approx(0.5)


def test_no_truth_gives_null_columns_never_invented() -> None:
    sc = teacher_scorecard([avoid("nails", [0, 0, 1, 1])], [None])
    assert sc.answers == 0 and all(v is None for v in sc.columns().values())
    assert empty_columns() == dict.fromkeys(COLUMNS)
    with pytest.raises(ValueError):
        teacher_scorecard([None], [])


def test_daily_metrics_has_nullable_teacher_columns() -> None:
    for name in COLUMNS:
        assert DAILY_METRICS.field(name).nullable
