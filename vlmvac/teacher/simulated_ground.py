"""A simulated grounder that boxes from a world frame's ground truth, with the misses, loose boxes
and false positives of a `TeacherProfile` (none for the oracle), scored as OWL-ViT scores:
deterministic per (seed, frame_id)."""

from __future__ import annotations

import numpy as np

from vlmvac.teacher import profile as prof
from vlmvac.teacher.parse import NONE_ITEM, normalise_item
from vlmvac.teacher.profile import TeacherProfile
from vlmvac.teacher.simulated import (
    canonical_item,
    describes,
    error_group,
    resolve_profile,
    seeded_rng,
    truth_of,
)
from vlmvac.types import AVOID, Frame, empty_boxes


class SimulatedGrounder:
    """Grounds from `frame.truth` as OWL-ViT would: jittered truth boxes scored 0.3-0.9 when the
    item is right, proposals under the grounding threshold (0.1) otherwise; its
    `TeacherProfile` misses (the item's box scored under the threshold), loosens boxes and adds
    false positives on things in the image (none for `oracle`, the default here)."""

    name = "simulated"
    needs_truth = True

    def __init__(
        self,
        seed: int = 0,
        jitter: float = 0.05,
        profile: TeacherProfile | str = "oracle",
        error_scale: float = 1.0,
    ):
        self.seed = seed
        self.jitter = jitter
        self.profile = resolve_profile(profile, error_scale)

    def __repr__(self) -> str:
        extra = "" if self.profile.is_oracle else f", profile={self.profile.name!r}"
        return f"SimulatedGrounder(seed={self.seed}, jitter={self.jitter}{extra})"

    def ground(self, frame: Frame, item: str, count: int) -> tuple[np.ndarray, np.ndarray]:
        """Top-max(count, 1) boxes (float32 pixel xyxy) and scores, best first."""
        truth = truth_of(frame, "the simulated grounder")
        if normalise_item(item) == NONE_ITEM:
            return empty_boxes(), np.zeros((0,), np.float32)
        rng = np.random.default_rng(
            seeded_rng(self.seed, "ground", frame.frame_id, item).getrandbits(64)
        )
        h, w = frame.image.shape[:2]
        n = max(int(count), 1)
        erring = not self.profile.is_oracle
        named = canonical_item(item) == truth.item
        # An open-vocabulary query by a look-alike's name or in free words still finds the item,
        # less often (miss_description).
        alike = erring and canonical_item(item) in prof.LOOK_ALIKES.get(truth.item, ())
        described = not named and (alike or describes(item, truth.item))
        right = (named or described) and truth.action == "avoid"
        found = truth.boxes[truth.classes == AVOID] if right else empty_boxes()
        if not right and rng.random() < 0.5:
            return empty_boxes(), np.zeros((0,), np.float32)
        size = np.concatenate([found[:, 2:] - found[:, :2]] * 2, axis=1)
        boxes = found + rng.normal(0.0, self.jitter, found.shape) * size
        scores = rng.uniform(0.3, 0.9, len(found))
        if right and erring:
            boxes, scores = self._errors(frame, found, boxes, scores, described)
        elif erring:
            boxes, scores = self._absent(frame)
        # A real grounder always ranks background proposals too, scored under its threshold.
        k = 2 if right else n
        wh = rng.uniform(0.1, 0.3, (k, 2)) * (w, h)
        xy = rng.uniform(0, 1, (k, 2)) * ((w, h) - wh)
        boxes = np.concatenate([boxes, np.concatenate([xy, xy + wh], axis=1)])
        scores = np.concatenate([scores, rng.uniform(0.01, 0.09, k)])
        boxes = np.clip(boxes, 0, [w, h, w, h])
        order = np.argsort(-scores, kind="stable")[:n]
        return boxes[order].astype(np.float32), scores[order].astype(np.float32)

    def _stream(self, frame: Frame, knob: str, *extra: str) -> np.random.Generator:
        """The knob's stream on this frame (tied to its item and floor for a share of frames)."""
        group = error_group(frame.truth)
        return prof.tied(self.seed, frame.frame_id, knob, group, self.profile.consistency, *extra)

    def _errors(
        self,
        frame: Frame,
        found: np.ndarray,
        boxes: np.ndarray,
        scores: np.ndarray,
        described: bool,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Missed items, loose boxes and a false positive; own streams per knob.

        A missed item keeps its box as a proposal scored under the threshold (OWL-ViT ranks it,
        unsure), so the label rule drops it.
        """
        p, truth = self.profile, frame.truth
        boxes, scores = boxes.copy(), scores.copy()
        for j, true_box in enumerate(found):
            misses = miss_rates(p, truth.item, truth.floor, frame.image, true_box, j, described)
            p_miss = 1.0 - float(np.prod([1.0 - m for m in misses.values()]))
            g = self._stream(frame, "miss", str(j))
            if g.random() < p_miss:
                scores[j] = g.uniform(0.02, 0.09)
            g = self._stream(frame, "box_loose", str(j))
            if g.random() < p.box_loose:
                target = float(np.clip(g.normal(p.loose_iou_mean, p.loose_iou_sd), 0.15, 0.95))
                boxes[j] = loose_box(g, true_box, target)
        g = self._stream(frame, "extra_box")
        if len(found) and g.random() < p.extra_box:
            boxes = np.concatenate([boxes, [false_positive(g, frame.image, found)]])
            scores = np.concatenate([scores, [g.uniform(p.extra_score_low, p.extra_score_high)]])
        return boxes.reshape(-1, 4), scores

    def _absent(self, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        """Queried for an item that is not there: sometimes a texture or debris spot scores
        above the threshold (`absent_box`)."""
        p = self.profile
        g = self._stream(frame, "absent_box")
        if g.random() >= p.absent_box:
            return empty_boxes(), np.zeros((0,), np.float32)
        truth = frame.truth
        h, w = frame.image.shape[:2]
        side = g.uniform(0.08, 0.2) * min(h, w)
        avoid = truth.boxes[truth.classes == AVOID]
        box = salient_box(g, frame.image, (side, side), avoid)
        return box[None], np.array([g.uniform(p.extra_score_low, p.extra_score_high)])


def miss_rates(
    p: TeacherProfile,
    item: str,
    floor: str,
    image: np.ndarray,
    box: np.ndarray,
    index: int,
    described: bool = False,
) -> dict[str, float]:
    """The miss knobs that apply to one true box (its rate each); they combine independently."""
    out = {"miss_base": p.miss_base}
    if prof.size_of(item) == "small":
        out["miss_small"] = p.miss_small
    if prof.is_thin(item):
        out["miss_thin"] = p.miss_thin
    if prof.contrast(image, box) < prof.LOW_CONTRAST:
        out["miss_low_contrast"] = p.miss_low_contrast
    if prof.is_translucent(item):
        out["miss_translucent"] = p.miss_translucent
    if prof.is_busy(floor):
        out["miss_busy_floor"] = p.miss_busy_floor
    if index > 0:
        out["miss_second"] = p.miss_second
    if described:
        out["miss_description"] = p.miss_description
    return out


def loose_box(g: np.random.Generator, box: np.ndarray, target: float) -> np.ndarray:
    """A box whose IoU with `box` is `target`: grown, shrunk or shifted (one, drawn)."""
    x0, y0, x1, y1 = (float(v) for v in box)
    cx, cy, bw, bh = (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0
    mode = int(g.integers(3))
    if mode == 0:  # grown about the centre: IoU = 1 / k^2
        k = 1.0 / np.sqrt(target)
        return np.array([cx - k * bw / 2, cy - k * bh / 2, cx + k * bw / 2, cy + k * bh / 2])
    if mode == 1:  # shrunk about the centre: IoU = k^2
        k = np.sqrt(target)
        return np.array([cx - k * bw / 2, cy - k * bh / 2, cx + k * bw / 2, cy + k * bh / 2])
    d = (1.0 - target) / (1.0 + target)  # shifted by d of its side: IoU = (1 - d) / (1 + d)
    if g.random() < 0.5:
        dx = d * bw * (1 if g.random() < 0.5 else -1)
        return np.array([x0 + dx, y0, x1 + dx, y1])
    dy = d * bh * (1 if g.random() < 0.5 else -1)
    return np.array([x0, y0 + dy, x1, y1 + dy])


def false_positive(g: np.random.Generator, image: np.ndarray, found: np.ndarray) -> np.ndarray:
    """A false positive where a grounder puts one: on part of an item (a third of it and the
    floor beside it; IoU 1/3 at most, clipped or not) or on the most item-like spot of the
    floor."""
    bw, bh = found[0, 2:] - found[0, :2]
    if g.random() < 0.5:
        x0, y0, x1, y1 = (float(v) for v in found[int(g.integers(len(found)))])
        w, h = x1 - x0, y1 - y0
        side = int(g.integers(4))
        if side == 0:
            return np.array([x0 - w / 2, y0, x0 + w / 3, y1])
        if side == 1:
            return np.array([x1 - w / 3, y0, x1 + w / 2, y1])
        if side == 2:
            return np.array([x0, y0 - h / 2, x1, y0 + h / 3])
        return np.array([x0, y1 - h / 3, x1, y1 + h / 2])
    return salient_box(g, image, (bw, bh), found)


def salient_box(
    g: np.random.Generator, image: np.ndarray, wh: tuple[float, float], avoid: np.ndarray
) -> np.ndarray:
    """A box of size `wh` on the highest-contrast of 16 random spots clear of `avoid` boxes."""
    h, w = image.shape[:2]
    bw, bh = min(float(wh[0]), w - 1.0), min(float(wh[1]), h - 1.0)
    best, best_c = None, -1.0
    for _ in range(16):
        x, y = g.uniform(0, w - bw), g.uniform(0, h - bh)
        box = np.array([x, y, x + bw, y + bh])
        if (
            len(avoid)
            and (
                (np.minimum(avoid[:, 2], box[2]) > np.maximum(avoid[:, 0], box[0]))
                & (np.minimum(avoid[:, 3], box[3]) > np.maximum(avoid[:, 1], box[1]))
            ).any()
        ):
            continue
        c = prof.contrast(image, box)
        if c > best_c:
            best, best_c = box, c
    if best is None:  # every spot touched an item: any spot
        x, y = g.uniform(0, w - bw), g.uniform(0, h - bh)
        best = np.array([x, y, x + bw, y + bh])
    return best
