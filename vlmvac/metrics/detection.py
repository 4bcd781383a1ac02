"""Detection metrics at the gate: box IoU, greedy matching, micro P/R/F1, calibration error."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vlmvac.types import Detections, Label


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU of xyxy boxes: (N, 4) x (M, 4) -> (N, M)."""
    a = np.asarray(a, np.float64).reshape(-1, 4)
    b = np.asarray(b, np.float64).reshape(-1, 4)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(-1)
    area_a = np.clip(a[:, 2:] - a[:, :2], 0, None).prod(-1)
    area_b = np.clip(b[:, 2:] - b[:, :2], 0, None).prod(-1)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def match_boxes(
    boxes: np.ndarray,
    scores: np.ndarray,
    classes: np.ndarray,
    label_boxes: np.ndarray,
    label_classes: np.ndarray,
    iou: float = 0.5,
) -> np.ndarray:
    """Greedy matching by descending score within each class: a bool per predicted box (matched)."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    scores = np.asarray(scores).reshape(-1)
    classes = np.asarray(classes).reshape(-1)
    label_boxes = np.asarray(label_boxes, np.float64).reshape(-1, 4)
    label_classes = np.asarray(label_classes).reshape(-1)
    correct = np.zeros(len(boxes), bool)
    if len(boxes) == 0 or len(label_boxes) == 0:
        return correct
    ious = box_iou(boxes, label_boxes)
    ious[classes[:, None] != label_classes[None, :]] = -1.0
    taken = np.zeros(len(label_boxes), bool)
    for i in np.argsort(-scores, kind="stable"):
        cand = np.where(taken, -1.0, ious[i])
        j = int(np.argmax(cand))
        if cand[j] >= iou:
            taken[j] = True
            correct[i] = True
    return correct


def match(
    dets: Detections,
    label_boxes: np.ndarray,
    label_classes: np.ndarray,
    conf: float = 0.9,
    iou: float = 0.5,
) -> tuple[int, int, int]:
    """(tp, fp, fn) of one frame's boxes at confidence >= conf, greedy by score, same class."""
    keep = np.asarray(dets.scores).reshape(-1) >= conf
    correct = match_boxes(
        np.asarray(dets.boxes).reshape(-1, 4)[keep],
        np.asarray(dets.scores).reshape(-1)[keep],
        np.asarray(dets.classes).reshape(-1)[keep],
        label_boxes,
        label_classes,
        iou,
    )
    tp = int(correct.sum())
    return tp, int(len(correct) - tp), int(len(np.asarray(label_classes).reshape(-1)) - tp)


@dataclass
class PRF1:
    """Micro-averaged precision, recall and F1 with the counts behind them."""

    precision: float
    recall: float
    f1: float
    tp: int
    fp: int
    fn: int

    @classmethod
    def from_counts(cls, tp: int, fp: int, fn: int) -> PRF1:
        """P = tp/(tp+fp) (0 with no predictions), R = tp/(tp+fn) (0 with no truth), F1 = 2PR/(P+R)."""
        p = tp / (tp + fp) if tp + fp else 0.0
        r = tp / (tp + fn) if tp + fn else 0.0
        f1 = 2 * p * r / (p + r) if p + r else 0.0
        return cls(p, r, f1, tp, fp, fn)


def _frame_weights(dets_list, labels, weights) -> Sequence[float]:
    if len(dets_list) != len(labels):
        raise ValueError(f"{len(dets_list)} detections for {len(labels)} labels")
    return [1] * len(labels) if weights is None else weights


def evaluate(
    dets_list: Sequence[Detections],
    labels: Sequence[Label],
    conf: float = 0.9,
    iou: float = 0.5,
    weights: Sequence[float] | None = None,
) -> PRF1:
    """Micro P/R/F1 over all frames' boxes at confidence >= conf and IoU >= iou.

    `weights` (one per frame) make the counts an estimate for a larger population, e.g. 1/fraction
    for frames that are a random sample of their kind. `evaluate_paper` is the paper's
    class-averaged F1.
    """
    weights = _frame_weights(dets_list, labels, weights)
    tp = fp = fn = 0
    for d, lab, w in zip(dets_list, labels, weights, strict=True):
        t, f, n = match(d, lab.boxes, lab.classes, conf, iou)
        tp, fp, fn = tp + w * t, fp + w * f, fn + w * n
    return PRF1.from_counts(tp, fp, fn)


def evaluate_paper(
    dets_list: Sequence[Detections],
    labels: Sequence[Label],
    conf: float = 0.9,
    iou: float = 0.5,
    weights: Sequence[float] | None = None,
    n_classes: int = 2,
) -> PRF1:
    """The paper's metric as we compute it: at conf >= 0.9 exactly, boxes matched greedily by
    score (same class, IoU >= 0.5), P and R per class averaged over the classes, F1 = 2PR/(P+R).

    The paper reports ultralytics' `val(conf=0.9)`, which differs in one way: it keeps the
    predictions at conf >= 0.9 but reports P and R at the confidence (at or above 0.9) where its
    smoothed, interpolated mean-F1 curve peaks, so its F1 is never below a good threshold's. Its
    matcher (8.4: greedy by confidence, each box taking its best free target) marks the same boxes
    as `match_boxes`; at conf 0.9 its own curves give exactly these P and R
    (tests/metrics/test_metrics.py, against `ultralytics.utils.metrics.ap_per_class`). Where boxes just
    above 0.9 are mostly wrong, its F1 is far above this one (docs/protocol.md).

    Only classes with at least one labelled box count (as in ultralytics); a class with labels but
    no prediction has P = R = 0. The counts returned are the totals over classes.
    """
    weights = _frame_weights(dets_list, labels, weights)
    tp, fp, n_true = np.zeros(n_classes), np.zeros(n_classes), np.zeros(n_classes)
    for d, lab, w in zip(dets_list, labels, weights, strict=True):
        keep = np.asarray(d.scores).reshape(-1) >= conf
        classes = np.asarray(d.classes).reshape(-1)[keep]
        correct = match_boxes(
            np.asarray(d.boxes).reshape(-1, 4)[keep],
            np.asarray(d.scores).reshape(-1)[keep],
            classes,
            lab.boxes,
            lab.classes,
            iou,
        )
        tp += w * np.bincount(classes[correct], minlength=n_classes)[:n_classes]
        fp += w * np.bincount(classes[~correct], minlength=n_classes)[:n_classes]
        lc = np.asarray(lab.classes, np.int64).reshape(-1)
        n_true += w * np.bincount(lc, minlength=n_classes)[:n_classes]
    present = n_true > 0
    if not present.any():
        return PRF1(0.0, 0.0, 0.0, 0, int(fp.sum()), 0)
    pred = tp + fp
    p_c = np.where(pred > 0, tp / np.maximum(pred, 1e-12), 0.0)[present]
    r_c = (tp / np.maximum(n_true, 1e-12))[present]
    p, r = float(p_c.mean()), float(r_c.mean())
    f1 = 2 * p * r / (p + r) if p + r else 0.0
    return PRF1(
        p, r, f1, int(round(tp.sum())), int(round(fp.sum())), int(round((n_true - tp).sum()))
    )


def ap_inputs(
    dets_list: Sequence[Detections], labels: Sequence[Label], conf: float = 0.9, iou: float = 0.5
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What `ultralytics.utils.metrics.ap_per_class` takes, from our matching: `tp` (N, 1) bool,
    `conf` (N,), `pred_cls` (N,) of every box at confidence >= conf, and `target_cls` (M,)."""
    tp, scores, pred, target = [], [], [], []
    for d, lab in zip(dets_list, labels, strict=True):
        s = np.asarray(d.scores, np.float64).reshape(-1)
        keep = s >= conf
        classes = np.asarray(d.classes, np.int64).reshape(-1)[keep]
        tp.append(
            match_boxes(
                np.asarray(d.boxes).reshape(-1, 4)[keep],
                s[keep],
                classes,
                lab.boxes,
                lab.classes,
                iou,
            )
        )
        scores.append(s[keep])
        pred.append(classes)
        target.append(np.asarray(lab.classes, np.int64).reshape(-1))
    cat = [np.concatenate(x) if x else np.zeros(0) for x in (tp, scores, pred, target)]
    return (
        cat[0].astype(bool).reshape(-1, 1),
        cat[1],
        cat[2].astype(np.int64),
        cat[3].astype(np.int64),
    )


def box_correctness(
    dets_list: Sequence[Detections],
    labels: Sequence[Label],
    iou: float = 0.5,
    min_score: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Every box's score and whether it matches a true box (for calibration error)."""
    scores, correct = [], []
    for d, lab in zip(dets_list, labels, strict=True):
        s = np.asarray(d.scores).reshape(-1)
        keep = s >= min_score
        c = match_boxes(
            np.asarray(d.boxes).reshape(-1, 4)[keep],
            s[keep],
            np.asarray(d.classes)[keep],
            lab.boxes,
            lab.classes,
            iou,
        )
        scores.append(s[keep])
        correct.append(c)
    if not scores:
        return np.zeros(0, np.float64), np.zeros(0, bool)
    return np.concatenate(scores).astype(np.float64), np.concatenate(correct)


def reliability_table(scores: np.ndarray, correct: np.ndarray, n_bins: int = 10) -> list[dict]:
    """Per equal-width score bin: lo, hi, count, mean score and fraction correct (None if empty)."""
    scores = np.clip(np.asarray(scores, np.float64).reshape(-1), 0.0, 1.0)
    correct = np.asarray(correct, np.float64).reshape(-1)
    if scores.shape != correct.shape:
        raise ValueError("scores and correct must have the same length")
    # Bin i holds (lo, hi]; a score of exactly 0 goes to the first bin.
    idx = np.clip(np.ceil(scores * n_bins).astype(int) - 1, 0, n_bins - 1)
    rows = []
    for i in range(n_bins):
        m = idx == i
        n = int(m.sum())
        rows.append(
            {
                "lo": i / n_bins,
                "hi": (i + 1) / n_bins,
                "count": n,
                "mean_score": float(scores[m].mean()) if n else None,
                "accuracy": float(correct[m].mean()) if n else None,
            }
        )
    return rows


def expected_calibration_error(scores: np.ndarray, correct: np.ndarray, n_bins: int = 10) -> float:
    """ECE: the count-weighted mean |accuracy - mean score| over equal-width score bins."""
    rows = reliability_table(scores, correct, n_bins)
    total = sum(r["count"] for r in rows)
    if total == 0:
        return 0.0
    return float(
        sum(r["count"] * abs(r["accuracy"] - r["mean_score"]) for r in rows if r["count"]) / total
    )
