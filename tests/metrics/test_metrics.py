"""Known-answer tests for box IoU, gate matching, P/R/F1 and calibration error."""

from __future__ import annotations

import numpy as np
import pytest

from vlmvac.metrics.detection import (
    PRF1,
    ap_inputs,
    box_correctness,
    box_iou,
    evaluate,
    evaluate_paper,
    expected_calibration_error,
    match,
    reliability_table,
)
from vlmvac.types import AVOID, SUCK, Detections, Label, full_frame_box


def dets(boxes, scores, classes) -> Detections:
    return Detections(
        np.array(boxes, np.float32).reshape(-1, 4),
        np.array(scores, np.float32),
        np.array(classes, np.int64),
    )


def avoid_label(boxes) -> Label:
    b = np.array(boxes, np.float32).reshape(-1, 4)
    return Label("ring", "avoid", len(b), "gray carpet", b, np.full(len(b), AVOID))


def suck_label() -> Label:
    return Label("crumbs", "suck", 1, "gray carpet", full_frame_box(100, 100), np.array([SUCK]))


def test_box_iou_known_values():
    a = np.array([[0, 0, 10, 10], [0, 0, 10, 10]], np.float32)
    b = np.array([[0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30]], np.float32)
    iou = box_iou(a, b)
    assert iou.shape == (2, 3)
    np.testing.assert_allclose(iou[0], [1.0, 50 / 150, 0.0])
    assert box_iou(np.zeros((0, 4)), b).shape == (0, 3)
    # Degenerate (zero-area) boxes give 0, not NaN.
    assert box_iou([[1, 1, 1, 1]], [[1, 1, 1, 1]])[0, 0] == 0.0


def test_match_counts_tp_fp_fn_at_threshold():
    lab = avoid_label([[0, 0, 10, 10], [50, 50, 60, 60]])
    d = dets(
        [[0, 0, 10, 10], [1, 1, 10, 10], [50, 50, 60, 60], [80, 80, 90, 90]],
        [0.95, 0.92, 0.5, 0.99],
        [AVOID, AVOID, AVOID, AVOID],
    )
    # At 0.9: box 0 matches, box 1 is a duplicate (fp), box 3 hits nothing (fp), item 2 missed.
    assert match(d, lab.boxes, lab.classes, conf=0.9) == (1, 2, 1)
    # At 0.4 the 0.5 box also counts.
    assert match(d, lab.boxes, lab.classes, conf=0.4) == (2, 2, 0)


def test_match_is_greedy_by_score_and_class_aware():
    lab = avoid_label([[0, 0, 10, 10]])
    # The lower-scored box overlaps better, but greedy-by-score gives the match to the higher one.
    d = dets([[0, 0, 10, 10], [0, 0, 10, 8]], [0.91, 0.99], [AVOID, AVOID])
    tp, fp, fn = match(d, lab.boxes, lab.classes)
    assert (tp, fp, fn) == (1, 1, 0)
    # A suck box on the item's position is the wrong class: fp, and the item is missed.
    d2 = dets([[0, 0, 10, 10]], [0.99], [SUCK])
    assert match(d2, lab.boxes, lab.classes) == (0, 1, 1)


def test_iou_threshold_is_inclusive():
    lab = avoid_label([[0, 0, 10, 10]])
    d = dets([[0, 0, 10, 5]], [0.95], [AVOID])  # IoU exactly 0.5
    assert match(d, lab.boxes, lab.classes, iou=0.5) == (1, 0, 0)
    assert match(d, lab.boxes, lab.classes, iou=0.51) == (0, 1, 1)


def test_evaluate_micro_averages_over_frames():
    labels = [avoid_label([[0, 0, 10, 10]]), suck_label(), avoid_label([[5, 5, 20, 20]])]
    preds = [
        dets([[0, 0, 10, 10]], [0.97], [AVOID]),  # tp
        dets([[0, 0, 100, 100], [3, 3, 9, 9]], [0.93, 0.95], [SUCK, AVOID]),  # tp + fp
        dets([[5, 5, 20, 20]], [0.6], [AVOID]),  # below the gate: fn
    ]
    r = evaluate(preds, labels, conf=0.9)
    assert (r.tp, r.fp, r.fn) == (2, 1, 1)
    assert r.precision == pytest.approx(2 / 3)
    assert r.recall == pytest.approx(2 / 3)
    assert r.f1 == pytest.approx(2 / 3)


def test_prf1_edge_cases():
    assert PRF1.from_counts(0, 0, 5) == PRF1(0.0, 0.0, 0.0, 0, 0, 5)
    assert PRF1.from_counts(0, 0, 0).f1 == 0.0
    r = PRF1.from_counts(3, 1, 0)
    assert (r.precision, r.recall) == (0.75, 1.0)
    assert r.f1 == pytest.approx(2 * 0.75 / 1.75)
    with pytest.raises(ValueError):
        evaluate([Detections.empty()], [])


def test_empty_detections_are_all_misses():
    lab = avoid_label([[0, 0, 10, 10], [20, 20, 30, 30]])
    assert match(Detections.empty(), lab.boxes, lab.classes) == (0, 0, 2)


def test_ece_known_values():
    # Perfectly calibrated: scores 0.25 right 1 in 4 times, 0.75 right 3 in 4 times.
    scores = np.array([0.25] * 4 + [0.75] * 4)
    correct = np.array([1, 0, 0, 0, 1, 1, 1, 0], bool)
    assert expected_calibration_error(scores, correct) == pytest.approx(0.0)
    # Always 0.9 but right half the time: ECE 0.4.
    assert expected_calibration_error(np.full(10, 0.9), np.arange(10) % 2 == 0) == pytest.approx(
        0.4
    )
    # Two bins, weighted by count: 6 at 0.95 all right (0.05), 4 at 0.15 all right (0.85).
    s = np.array([0.95] * 6 + [0.15] * 4)
    assert expected_calibration_error(s, np.ones(10, bool)) == pytest.approx(
        0.6 * 0.05 + 0.4 * 0.85
    )
    assert expected_calibration_error(np.zeros(0), np.zeros(0, bool)) == 0.0


def test_reliability_table_bins():
    rows = reliability_table(np.array([0.0, 0.05, 0.1, 0.55, 1.0]), np.array([0, 0, 1, 1, 1]), 10)
    assert len(rows) == 10
    assert rows[0]["count"] == 3  # 0.0, 0.05 and 0.1 (bins are (lo, hi], 0 in the first)
    assert rows[0]["accuracy"] == pytest.approx(1 / 3)
    assert rows[5]["count"] == 1 and rows[9]["count"] == 1
    assert rows[3]["mean_score"] is None and rows[3]["accuracy"] is None
    assert sum(r["count"] for r in rows) == 5


def test_box_correctness_pairs_scores_with_matches():
    labels = [avoid_label([[0, 0, 10, 10]]), suck_label()]
    preds = [
        dets([[0, 0, 10, 10], [40, 40, 50, 50]], [0.8, 0.3], [AVOID, AVOID]),
        dets([[0, 0, 100, 100]], [0.7], [SUCK]),
    ]
    s, c = box_correctness(preds, labels)
    np.testing.assert_allclose(s, [0.8, 0.3, 0.7], rtol=1e-6)
    assert c.tolist() == [True, False, True]
    s2, _ = box_correctness(preds, labels, min_score=0.5)
    assert len(s2) == 2


def test_weights_scale_a_sampled_frame_like_the_frames_it_stands_for():
    from vlmvac.metrics.detection import evaluate
    from vlmvac.types import AVOID, Detections, Label

    box = np.array([[10, 10, 20, 20]], np.float32)
    hit = Detections(box, np.array([0.95], np.float32), np.array([AVOID]))
    miss = Detections.empty()
    lab = Label("ring", "avoid", 1, "gray carpet", box, np.array([AVOID]))
    plain = evaluate([hit, miss], [lab, lab])
    weighted = evaluate([hit, miss], [lab, lab], weights=[3.0, 1.0])
    assert (plain.tp, plain.fn, plain.recall) == (1, 1, 0.5)
    assert (weighted.tp, weighted.fn, weighted.recall) == (3.0, 1.0, 0.75)


def _random_case(seed: int) -> tuple[list[Detections], list[Label]]:
    """3-11 frames of 0-3 true boxes: most found (jittered, a tenth with the wrong class), 0-2
    stray boxes each, every score uniform in [0.85, 1] so some fall below the 0.9 cut."""
    rng = np.random.default_rng(seed)
    out_dets, out_labels = [], []
    for _ in range(int(rng.integers(3, 12))):
        n = int(rng.integers(0, 4))
        xy, wh = rng.uniform(0, 100, (n, 2)), rng.uniform(8, 40, (n, 2))
        true_boxes, true_classes = np.concatenate([xy, xy + wh], 1), rng.integers(0, 2, n)
        boxes, scores, classes = [], [], []
        for b, c in zip(true_boxes, true_classes):
            if rng.random() < 0.8:
                boxes.append(b + rng.normal(0, rng.uniform(0.5, 6), 4))
                scores.append(rng.uniform(0.85, 1.0))
                classes.append(c if rng.random() < 0.9 else 1 - c)
        for _ in range(int(rng.integers(0, 3))):
            xy, wh = rng.uniform(0, 100, 2), rng.uniform(8, 40, 2)
            boxes.append(np.concatenate([xy, xy + wh]))
            scores.append(rng.uniform(0.85, 1.0))
            classes.append(int(rng.integers(0, 2)))
        out_dets.append(dets(np.reshape(boxes, (-1, 4)), scores, np.asarray(classes, np.int64)))
        out_labels.append(Label("x", "avoid", 1, "floor", true_boxes, true_classes))
    return out_dets, out_labels


@pytest.fixture(scope="module")
def ultralytics_metrics():
    """ultralytics' own ap_per_class, box_iou and matcher (imported offline, as vlmvac does)."""
    from vlmvac.student.yolo_setup import import_ultralytics

    try:
        import_ultralytics()
    except ImportError:
        pytest.skip("ultralytics is not installed (pip install -e .[dev])")
    from ultralytics.models.yolo.detect import DetectionValidator
    from ultralytics.utils import metrics

    return metrics, DetectionValidator()


def _ultralytics_inputs(validator, dets_list, labels, conf=0.9):
    """ap_per_class's inputs with ultralytics' matcher: boxes at conf >= 0.9, by descending
    score (as its NMS hands them over), IoU 0.5 its first column."""
    import torch
    from ultralytics.utils.metrics import box_iou as u_box_iou

    tp, scores, pred, target = [], [], [], []
    for d, lab in zip(dets_list, labels):
        keep = d.scores >= conf
        order = np.argsort(-d.scores[keep], kind="stable")
        b, s, c = d.boxes[keep][order], d.scores[keep][order], d.classes[keep][order]
        if len(c) and len(lab.classes):
            iou = u_box_iou(torch.as_tensor(lab.boxes).float(), torch.as_tensor(b).float())
            m = validator.match_predictions(torch.as_tensor(c), torch.as_tensor(lab.classes), iou)
            tp.append(m.numpy()[:, :1])
        else:
            tp.append(np.zeros((len(c), 1), bool))
        scores.append(s), pred.append(c), target.append(lab.classes)
    return tuple(np.concatenate(x) for x in (tp, scores, pred, target))


# The largest |ultralytics F1 - ours| over these 200 cases is 0.050 (ultralytics 8.4.190), from
# its operating point alone: the matching and the P, R at conf 0.9 agree exactly.
ULTRALYTICS_F1_TOLERANCE = 0.06


def test_the_paper_metric_against_ultralytics_own_ap_per_class(ultralytics_metrics):
    metrics, validator = ultralytics_metrics
    gaps = []
    for seed in range(200):
        dets_list, labels = _random_case(seed)
        for d, lab in zip(dets_list, labels):  # each frame: the same boxes matched
            tp, scores, _, _ = ap_inputs([d], [lab])
            order = np.argsort(-scores, kind="stable")
            assert np.array_equal(tp[order], _ultralytics_inputs(validator, [d], [lab])[0])
        theirs = _ultralytics_inputs(validator, dets_list, labels)
        ours = evaluate_paper(dets_list, labels, conf=0.9)
        if not len(theirs[3]):
            continue
        res = metrics.ap_per_class(*theirs)
        p, r, p_curve, r_curve = res[2], res[3], res[7], res[8]
        # x = 0 lies below every kept score: ultralytics' own curves at our operating point
        assert ours.precision == pytest.approx(p_curve[:, 0].mean(), abs=1e-9)
        assert ours.recall == pytest.approx(r_curve[:, 0].mean(), abs=1e-9)
        mp, mr = p.mean(), r.mean()
        gaps.append(abs((2 * mp * mr / (mp + mr) if mp + mr else 0.0) - ours.f1))
    assert max(gaps) <= ULTRALYTICS_F1_TOLERANCE and len(gaps) > 150
    assert max(gaps) > 0.01  # the operating points do differ on some cases


def test_where_the_operating_points_differ_a_lot(ultralytics_metrics):
    """Ten right boxes at 0.99 and ten stray ones just above the cut, at 0.91: at conf 0.9
    exactly P is 0.5 (F1 0.667); ultralytics moves to a confidence between the two groups, where
    R is 1 and its interpolated P 0.943 (F1 0.971)."""
    metrics, validator = ultralytics_metrics
    frames, labels = [], []
    for k in range(10):
        box = [10.0 * k, 0.0, 10.0 * k + 8, 8.0]
        stray = [10.0 * k, 50.0, 10.0 * k + 8, 58.0]
        frames.append(dets([box, stray], [0.99, 0.91], [AVOID, AVOID]))
        labels.append(avoid_label([box]))
    ours = evaluate_paper(frames, labels, conf=0.9)
    res = metrics.ap_per_class(*_ultralytics_inputs(validator, frames, labels))
    mp, mr = res[2].mean(), res[3].mean()
    theirs = 2 * mp * mr / (mp + mr)
    assert (ours.precision, ours.recall) == (0.5, 1.0) and ours.f1 == pytest.approx(2 / 3)
    assert theirs > 0.95 and theirs - ours.f1 > 0.28
