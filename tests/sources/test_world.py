"""Tests for the synthetic household world: determinism, schedule, labels, looks."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest

from vlmvac.sources.world import (
    ACTION,
    CATEGORIES,
    ROOMS,
    day_plan,
    make_day,
    make_frames,
    render_frame,
    room_for_day,
    save_mosaic,
)
from vlmvac.sources.world.render import iou
from vlmvac.types import AVOID, SUCK, full_frame_box

AVOID_CATS = [c for c in CATEGORIES if ACTION[c] == "avoid"]
SPECIFIC = {
    "gray carpet": {"pet feces", "ring", "chair leg", "socks"},
    "wooden floor": {"puzzle piece", "paperclip", "USB drive", "nails"},
    "zigzag carpet": {"lego", "puzzle piece", "ring", "USB drive"},
}
COMMON = {"crumbs", "NONE", "sprinkles"}
ROOT = Path(__file__).resolve().parents[2]


def _digest(frames) -> str:
    h = hashlib.sha256()
    for f in frames:
        h.update(f.frame_id.encode())
        h.update(f.image.tobytes())
        h.update(f.truth.boxes.tobytes())
    return h.hexdigest()


def _scene(room: str, category: str, key: int, size: int = 96):
    """The frame with the category and the same scene (floor, light, camera) without it."""
    img, label = render_frame(np.random.default_rng([11, key]), room, category, size)
    clean, _ = render_frame(np.random.default_rng([11, key]), room, "NONE", size)
    return img, clean, label


# ---- names and schedule ----


def test_names_are_canonical():
    assert ROOMS == ("gray carpet", "wooden floor", "zigzag carpet")
    assert len(CATEGORIES) == 12 and set(CATEGORIES) == COMMON | set().union(*SPECIFIC.values())
    assert {c for c, a in ACTION.items() if a == "suck"} == COMMON
    assert set(ACTION) == set(CATEGORIES) and set(ACTION.values()) == {"suck", "avoid"}


def test_rooms_cycle():
    assert [room_for_day(d) for d in range(1, 10)] == list(ROOMS) * 3
    with pytest.raises(ValueError):
        room_for_day(0)


def test_day_plan_counts_follow_paper():
    for day in range(1, 10):
        counts = Counter(day_plan(5, day))
        room = room_for_day(day)
        assert set(counts) == COMMON | SPECIFIC[room]
        for c, k in counts.items():
            lo, hi = (45, 55) if c in COMMON else (25, 35)
            assert lo <= k <= hi, (day, c, k)
        assert 235 <= sum(counts.values()) <= 305


def test_day_plan_is_shuffled_and_seeded():
    plan = day_plan(0, 1)
    assert plan == day_plan(0, 1)
    assert plan != day_plan(1, 1)
    assert len(set(plan[:20])) >= 4  # not grouped by category


@pytest.mark.parametrize("n", [7, 10, 41, 270, 300])
def test_frames_per_day_scaling_is_exact(n):
    for day in (1, 2, 3):
        counts = Counter(day_plan(2, day, n))
        assert sum(counts.values()) == n
        assert set(counts) == COMMON | SPECIFIC[room_for_day(day)]
    big = Counter(day_plan(2, 1, 270))
    assert min(big[c] for c in COMMON) > max(big[c] for c in SPECIFIC["gray carpet"])


def test_tiny_frames_per_day():
    assert len(day_plan(0, 1, 3)) == 3
    assert day_plan(0, 1, 0) == []


# ---- determinism ----


def test_same_args_same_bytes_and_seed_matters():
    a, b = make_day(3, 2, 14, 96), make_day(3, 2, 14, 96)
    assert _digest(a) == _digest(b)
    assert _digest(make_day(4, 2, 14, 96)) != _digest(a)
    assert [f.frame_id for f in a] == [f"w3-d2-{i:04d}" for i in range(14)]


def test_identical_in_another_process():
    code = (
        "import hashlib;from vlmvac.sources.world import make_day;h=hashlib.sha256()\n"
        "for f in make_day(9, 3, 10, 96): h.update(f.image.tobytes())\n"
        "print(h.hexdigest())"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    h = hashlib.sha256()
    for f in make_day(9, 3, 10, 96):
        h.update(f.image.tobytes())
    assert out.stdout.strip() == h.hexdigest()


def test_make_frames_tags_and_categories():
    a = make_frames(1, "wooden floor", 6, 96, tag="bench")
    assert [f.frame_id for f in a] == [f"w1-bench-{i:04d}" for i in range(6)]
    assert all(f.room == "wooden floor" and f.truth.floor == "wooden floor" for f in a)
    assert _digest(make_frames(1, "wooden floor", 6, 96, tag="bench")) == _digest(a)
    b = make_frames(1, "wooden floor", 6, 96, tag="heldout")
    assert not any(np.array_equal(x.image, y.image) for x, y in zip(a, b, strict=True))
    only = make_frames(0, "zigzag carpet", 8, 96, categories=["lego", "NONE"], tag="t")
    assert Counter(f.truth.item for f in only) == {"lego": 4, "NONE": 4}
    mix = Counter(f.truth.item for f in make_frames(0, "gray carpet", 27, 96, tag="p"))
    assert set(mix) == COMMON | SPECIFIC["gray carpet"] and mix["crumbs"] == 5


# ---- labels and images ----


@pytest.mark.parametrize("size", [96, 128, 320])
def test_label_invariants(size):
    for ri, room in enumerate(ROOMS):
        for ci, cat in enumerate(sorted(COMMON | SPECIFIC[room])):
            for k in range(2 if size < 320 else 1):
                img, lab = render_frame(np.random.default_rng([ri, ci, k]), room, cat, size)
                assert img.dtype == np.uint8 and img.shape == (size, size, 3)
                assert (lab.item, lab.action, lab.floor) == (cat, ACTION[cat], room)
                assert lab.boxes.dtype == np.float32 and lab.boxes.shape == (lab.count, 4)
                if lab.action == "suck":
                    assert lab.count == 1 and lab.classes.tolist() == [SUCK]
                    np.testing.assert_array_equal(lab.boxes, full_frame_box(size, size))
                    continue
                assert 1 <= lab.count <= 3 and lab.classes.tolist() == [AVOID] * lab.count
                b = lab.boxes
                assert (b >= 0).all() and (b[:, 2:] <= size).all()
                assert (b[:, 2:] - b[:, :2] >= 2).all()
                for i in range(len(b)):
                    for j in range(i):
                        assert iou(b[i], b[j]) < 0.3
                if cat != "chair leg":
                    side = (b[:, 2:] - b[:, :2]).max(axis=1) / size
                    assert (side > 0.03).all() and (side < 0.3).all(), (cat, side)


def test_counts_vary_between_one_and_three():
    counts = {
        render_frame(np.random.default_rng([3, k]), "wooden floor", "nails", 96)[1].count
        for k in range(30)
    }
    assert counts == {1, 2, 3}


def test_rooms_look_different():
    stats = {}
    for room in ROOMS:
        px = [f.image.reshape(-1, 3).astype(np.float32) for f in make_frames(0, room, 4, 96)]
        stats[room] = (np.mean([p.mean(0) for p in px], 0), np.mean([p.std(0) for p in px], 0))
    (gray, gray_sd), (wood, wood_sd), (zig, zig_sd) = (stats[r] for r in ROOMS)
    assert np.ptp(gray) < 10 and gray_sd.max() < 25  # a neutral, fine carpet
    assert wood[0] - wood[2] > 40 and wood_sd.max() < 35  # warm brown
    assert zig_sd[0] > 50 and zig_sd[2] > 35  # high-contrast blue/orange stripes


# ---- looks: items are visible and categories are distinct ----


def test_items_change_their_box_and_little_else():
    for ri, room in enumerate(ROOMS):
        for cat in sorted(SPECIFIC[room]):
            img, clean, lab = _scene(room, cat, ri * 100 + len(cat))
            diff = np.abs(img.astype(np.int16) - clean).max(axis=2)
            inside = np.zeros(diff.shape, bool)
            for x0, y0, x1, y1 in lab.boxes.round().astype(int):
                inside[max(0, y0 - 5) : y1 + 5, max(0, x0 - 5) : x1 + 5] = True
            x0, y0, x1, y1 = lab.boxes[0].round().astype(int)
            assert diff[y0:y1, x0:x1].mean() > 20, (room, cat)
            assert diff[~inside].max() <= 2, (room, cat)


def test_suck_debris_is_visible_and_none_is_clean():
    for key, room in enumerate(ROOMS):
        none, clean, _ = _scene(room, "NONE", key)
        assert np.array_equal(none, clean)
        changed = {}
        for cat in ("crumbs", "sprinkles"):
            img, clean, _ = _scene(room, cat, key)
            on = np.abs(img.astype(np.int16) - clean).max(axis=2) > 25
            assert on.mean() > 0.005, (room, cat)
            changed[cat] = img[on].astype(np.float32)
        # sprinkles are multicoloured, crumbs are all tan: far more colour spread
        assert changed["sprinkles"].std(axis=0).mean() > 1.3 * changed["crumbs"].std(axis=0).mean()


def _item_features(img, clean, box):
    x0, y0, x1, y1 = box.round().astype(int)
    crop = img[y0:y1, x0:x1].astype(np.float32)
    on = np.abs(crop - clean[y0:y1, x0:x1]).max(axis=2) > 30
    px = crop[on] if on.sum() > 3 else crop.reshape(-1, 3)
    w, h = x1 - x0, y1 - y0
    shape = [on.mean(), 4 * max(w, h) / img.shape[0], min(w, h) / max(w, h)]
    return np.r_[px.mean(0) / 255, px.std(0) / 64, shape]


def test_avoid_categories_are_separable():
    """A nearest-centroid classifier on colour and box-shape statistics beats chance by far."""
    x, y = [], []
    for ci, cat in enumerate(AVOID_CATS):
        rooms = [r for r in ROOMS if cat in SPECIFIC[r]]
        for k in range(16):
            img, clean, lab = _scene(rooms[k % len(rooms)], cat, 1000 * ci + k)
            x.append(_item_features(img, clean, lab.boxes[0]))
            y.append(ci)
    x, y = np.array(x), np.array(y)
    train = np.arange(len(x)) % 2 == 0
    centroids = np.stack([x[train & (y == c)].mean(0) for c in range(len(AVOID_CATS))])
    scale = x[train].std(0) + 1e-6
    dist = (((x[~train, None] - centroids[None]) / scale) ** 2).sum(-1)
    accuracy = (dist.argmin(1) == y[~train]).mean()
    assert accuracy > 0.45, accuracy  # chance is 1/9; 0.65 as drawn now


def test_save_mosaic(tmp_path):
    frames = make_frames(0, "gray carpet", 5, 96, tag="m")
    path = save_mosaic(frames, tmp_path / "sub" / "m.png", cols=3)
    sheet = cv2.imread(str(path))
    assert sheet is not None and sheet.shape[1] == 3 * 128 and sheet.shape[0] > 2 * 128
    with pytest.raises(ValueError):
        save_mosaic([], tmp_path / "x.png")
