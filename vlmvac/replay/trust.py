"""Which stored teacher answers tonight's buffer may train on: all of them (the paper), or those
the student that gated each frame does not contradict.

The gating student's predictions are out-of-sample for the frame (it was trained on earlier
days only) and stored with the frame (`frames.pred_*`), so a check costs no extra inference.

none       every answer (the paper)
agreement  hold out an answer the gating student confidently contradicts (co-teaching's and
           Unbiased Teacher's agreement idea, against our own student)
cleanlab   hold out the answers whose cleanlab object-detection label quality score from the
           same predictions is 0.1 or less (Tkachenko et al. 2023, "ObjectLab")
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

from vlmvac.metrics.detection import box_iou
from vlmvac.types import AVOID, SUCK, Detections, Label


class LabelCheck(Protocol):
    """Decides, per stored answer, whether the buffer may train on it."""

    name: str

    def keep(self, labels: Sequence[Label], preds: Sequence[Detections]) -> np.ndarray: ...


class TrustAll:
    """Every answer trains (the paper)."""

    name = "none"

    def keep(self, labels: Sequence[Label], preds: Sequence[Detections]) -> np.ndarray:
        """All True."""
        return np.ones(len(labels), bool)


class Agreement:
    """Hold out an answer that the gating student contradicts at confidence >= `conf`: an avoid
    box where the label says suck, a suck view where it says avoid, or an avoid box that no label
    box overlaps at IoU 0.5 (a missed item or a box put elsewhere)."""

    name = "agreement"

    def __init__(self, conf: float = 0.5):
        self.conf = float(conf)

    def contradicts(self, label: Label, pred: Detections) -> bool:
        """Whether the student's confident boxes disagree with the label."""
        sure = pred.scores >= self.conf
        avoid = pred.boxes[sure & (pred.classes == AVOID)]
        if label.action == "suck":
            return len(avoid) > 0
        if (sure & (pred.classes == SUCK)).any():
            return True
        theirs = label.boxes[label.classes == AVOID]
        if not len(avoid):
            return False
        if not len(theirs):
            return True
        return bool((box_iou(avoid, theirs).max(axis=1) < 0.5).any())

    def keep(self, labels: Sequence[Label], preds: Sequence[Detections]) -> np.ndarray:
        """False where the student contradicts the label."""
        return np.array([not self.contradicts(lab, p) for lab, p in zip(labels, preds)], bool)


class CleanlabCheck:
    """Hold out the answers whose cleanlab object-detection label quality score, from the gating
    student's predictions, is at or under `threshold` (cleanlab: `pip install cleanlab`, in the
    dev extra)."""

    name = "cleanlab"

    def __init__(self, threshold: float = 0.1):
        self.threshold = float(threshold)

    def keep(self, labels: Sequence[Label], preds: Sequence[Detections]) -> np.ndarray:
        """False where cleanlab scores the label as an issue (overlooked, swapped or badly
        placed box). `rank.get_label_quality_scores`, not `filter.find_label_issues`: the latter
        forks a multiprocessing pool, which crashes in a process that runs Prefect's threads."""
        try:
            from cleanlab.object_detection.rank import get_label_quality_scores
        except ImportError as e:
            raise RuntimeError(
                "--label-check cleanlab needs cleanlab: pip install 'vlmvac[clean]'"
            ) from e
        if not len(labels):
            return np.ones(0, bool)
        given = [
            {"bboxes": lab.boxes.astype(np.float32), "labels": lab.classes.astype(np.int64)}
            for lab in labels
        ]
        scores = get_label_quality_scores(given, [_per_class(p) for p in preds], verbose=False)
        return np.asarray(scores) > self.threshold


def _per_class(p: Detections) -> np.ndarray:
    """cleanlab's prediction format: one (M, 5) array [x1, y1, x2, y2, score] per class."""
    out = np.empty(2, dtype=object)  # filled one by one: np.array would stack equal shapes
    for k in (AVOID, SUCK):
        mine = p.classes == k
        out[k] = np.concatenate([p.boxes[mine], p.scores[mine, None]], axis=1).astype(np.float32)
    return out
