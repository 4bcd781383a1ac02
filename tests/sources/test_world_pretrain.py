"""Tests for the pretraining world: determinism, disjointness from the rooms, labels, looks."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest

from vlmvac.sources.world import CATEGORIES, ROOMS, render_frame
from vlmvac.sources.world.paper.items import DRAWERS
from vlmvac.sources.world.pretrain import (
    PRETRAIN_CATEGORIES,
    PRETRAIN_FLOORS,
    PRETRAIN_WORLD_VERSION,
    PretrainFrame,
    make_pretrain_frames,
    render_pretrain_frame,
    save_pretrain_mosaic,
)
from vlmvac.sources.world.render import iou

ROOT = Path(__file__).resolve().parents[2]
S = 96
# sha256 of make_pretrain_frames(0, 8, 64) per PRETRAIN_WORLD_VERSION: pretrained weights are
# cached by a key holding the version, so any change to the pixels must come with a bump.
DIGESTS = {1: "51d4721b27fe1607d6a7095176638a8135abd1ab1bdf4fbfcb493dcd27bd9c53"}


def _digest(frames: list[PretrainFrame]) -> str:
    h = hashlib.sha256()
    for f in frames:
        for a in (f.image, f.boxes, f.classes):
            h.update(a.tobytes())
        h.update(f.floor.encode())
    return h.hexdigest()


def _bare(seed_key: list[int], floor: str, category: str, size: int = S):
    """A frame and the same scene (floor, light, camera) with nothing on the floor."""
    f = render_pretrain_frame(np.random.default_rng(seed_key), floor, category, size)
    bare = render_pretrain_frame(np.random.default_rng(seed_key), floor, None, size)
    return f, bare


# ---- names ----


def test_names_share_nothing_with_the_rooms():
    fold = {n.casefold() for n in (*ROOMS, *CATEGORIES, *DRAWERS)}
    assert not {n.casefold() for n in PRETRAIN_FLOORS} & fold
    assert not {n.casefold() for n in PRETRAIN_CATEGORIES} & fold
    assert len(set(PRETRAIN_FLOORS)) == len(PRETRAIN_FLOORS) >= 5
    assert len(set(PRETRAIN_CATEGORIES)) == len(PRETRAIN_CATEGORIES) >= 10
    assert isinstance(PRETRAIN_WORLD_VERSION, int)


# ---- determinism ----


def test_same_seed_same_pixels_other_seed_differs():
    a = make_pretrain_frames(3, 10, S)
    assert _digest(make_pretrain_frames(3, 10, S)) == _digest(a)
    b = make_pretrain_frames(4, 10, S)
    assert not any(np.array_equal(x.image, y.image) for x, y in zip(a, b, strict=True))
    # frame i depends on (seed, i) only: a longer set starts with the shorter one
    assert _digest(make_pretrain_frames(3, 20, S)[:10]) == _digest(a)


def test_identical_in_another_process():
    code = (
        "import hashlib;from vlmvac.sources.world.pretrain import make_pretrain_frames\n"
        "h=hashlib.sha256()\n"
        "for f in make_pretrain_frames(9, 6, 64):\n"
        "    for a in (f.image, f.boxes, f.classes): h.update(a.tobytes())\n"
        "    h.update(f.floor.encode())\n"
        "print(h.hexdigest())"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == _digest(make_pretrain_frames(9, 6, 64))


def test_pixels_pinned_to_the_version():
    got = _digest(make_pretrain_frames(0, 8, 64))
    want = DIGESTS.get(PRETRAIN_WORLD_VERSION)
    assert got == want, f"drawing changed: bump PRETRAIN_WORLD_VERSION, pin {got} in DIGESTS"


# ---- labels ----


@pytest.mark.parametrize("size", [96, 128, 320])
def test_label_invariants(size):
    for f in make_pretrain_frames(1, 26 if size < 320 else 13, size):
        assert f.image.dtype == np.uint8 and f.image.shape == (size, size, 3)
        assert f.floor in PRETRAIN_FLOORS
        k = len(f.boxes)
        assert f.boxes.dtype == np.float32 and f.boxes.shape == (k, 4)
        assert f.classes.dtype == np.int64 and f.classes.shape == (k,) and k <= 3
        assert ((f.classes >= 0) & (f.classes < len(PRETRAIN_CATEGORIES))).all()
        b = f.boxes
        assert (b >= 0).all() and (b[:, 2:] <= size).all()
        assert (b[:, 2:] - b[:, :2] >= 2).all()
        side = (b[:, 2:] - b[:, :2]).max(axis=1) / size
        assert ((side > 0.03) & (side < 0.45)).all(), side
        for i in range(k):
            for j in range(i):
                assert iou(b[i], b[j]) < 0.3


def test_boxes_cover_the_drawn_pixels():
    """Each box differs clearly from the bare floor; nothing changes away from the boxes."""
    for ci, cat in enumerate(PRETRAIN_CATEGORIES):
        for k, floor in enumerate(PRETRAIN_FLOORS):
            f, bare = _bare([9, ci, k], floor, cat)
            assert PRETRAIN_CATEGORIES.index(cat) == f.classes[0]
            diff = np.abs(f.image.astype(np.int16) - bare.image).max(axis=2)
            near = np.zeros(diff.shape, bool)
            for x0, y0, x1, y1 in f.boxes.round().astype(int):
                d = diff[y0:y1, x0:x1]
                assert (d > 15).mean() > 0.15 and d.max() > 30, (cat, floor)
                near[max(0, y0 - 5) : y1 + 5, max(0, x0 - 5) : x1 + 5] = True
            assert diff[~near].max() <= 2, (cat, floor)


def test_empty_floor_and_unknown_names():
    f, bare = _bare([2, 5], PRETRAIN_FLOORS[0], "coin")
    assert len(f.boxes) >= 1 and f.floor == bare.floor == PRETRAIN_FLOORS[0]
    assert bare.boxes.shape == (0, 4) and bare.classes.shape == (0,)
    assert not np.array_equal(f.image, bare.image)
    with pytest.raises(ValueError):
        render_pretrain_frame(np.random.default_rng(0), PRETRAIN_FLOORS[0], "ring", S)
    with pytest.raises(ValueError):
        render_pretrain_frame(np.random.default_rng(0), "gray carpet", "coin", S)


def test_categories_and_floors_spread_evenly():
    n_cat, n_floor = len(PRETRAIN_CATEGORIES) + 1, len(PRETRAIN_FLOORS)
    n = 3 * n_cat * n_floor  # 273 frames
    frames = make_pretrain_frames(5, n, S)
    assert Counter(f.floor for f in frames) == {fl: n // n_floor for fl in PRETRAIN_FLOORS}
    assert sum(len(f.boxes) == 0 for f in frames) == n // n_cat
    per_cat = Counter(c for f in frames for c in set(f.classes.tolist()))
    assert set(per_cat) == set(range(len(PRETRAIN_CATEGORIES)))
    assert min(per_cat.values()) >= n // n_cat
    pairs = {(f.floor, int(c)) for f in frames for c in f.classes}
    for ci in range(len(PRETRAIN_CATEGORIES)):
        assert len({fl for fl, c in pairs if c == ci}) >= 4  # seen on most floors
    assert Counter(len(f.boxes) for f in frames).keys() >= {1, 2, 3}
    assert any(len(set(f.classes.tolist())) > 1 for f in frames)  # some frames mix categories


# ---- looks ----


def _floor_stats(img: np.ndarray) -> np.ndarray:
    """Mean and std colour, and mean horizontal/vertical gray gradient (x4), of a bare floor."""
    px = img.reshape(-1, 3).astype(np.float32)
    g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float32)
    grad = [4 * np.abs(np.diff(g, axis=a)).mean() for a in (1, 0)]
    return np.r_[px.mean(0), px.std(0), grad]


def _views(floor: str, key: int, k: int, offset: int = 0) -> np.ndarray:
    if floor in ROOMS:
        draw = [render_frame(np.random.default_rng([key, offset + i]), floor, "NONE", S)[0]
                for i in range(k)]  # fmt: skip
    else:
        draw = [render_pretrain_frame(np.random.default_rng([key, offset + i]), floor, None, S)
                .image for i in range(k)]  # fmt: skip
    return np.stack([_floor_stats(v) for v in draw])


def test_floors_differ_from_the_rooms_and_each_other():
    """Colour/texture statistics: every pretraining floor is far from the rooms and from the others,
    and a held-out view of one is never nearest to a room."""
    floors = (*ROOMS, *PRETRAIN_FLOORS)
    centre = {fl: _views(fl, 7, 6).mean(0) for fl in floors}
    for i, a in enumerate(floors):
        for b in floors[i + 1 :]:
            if a in ROOMS and b in ROOMS:
                continue
            dist = np.linalg.norm(centre[a] - centre[b])
            assert dist > 30, (a, b, dist)  # rooms among themselves: >= 60
    for fl in PRETRAIN_FLOORS:
        for v in _views(fl, 8, 4, offset=100):
            nearest = min(floors, key=lambda c, v=v: np.linalg.norm(v - centre[c]))
            assert nearest == fl, (fl, nearest)


def test_save_pretrain_mosaic(tmp_path):
    frames = make_pretrain_frames(0, 14, S)
    path = save_pretrain_mosaic(frames, tmp_path / "m.png", cols=7)
    sheet = cv2.imread(str(path))
    assert sheet is not None and sheet.shape[1] == 7 * 128 and sheet.shape[0] > 2 * 128
    assert {f.as_frame("x").truth.item for f in frames if not len(f.boxes)} == {"empty"}
