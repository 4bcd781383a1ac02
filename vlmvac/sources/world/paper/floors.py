"""The paper's three rooms: procedural floor textures and the per-frame camera view of a floor."""

from __future__ import annotations

import cv2
import numpy as np

from vlmvac.registry import Registry
from vlmvac.sources.world.textures import Floors, smooth_noise, streak_noise

ROOMS = ("gray carpet", "wooden floor", "zigzag carpet")


def _gray_carpet(rng: np.random.Generator, size: int) -> np.ndarray:
    """Fine gray fibre noise with gentle mottling."""
    fine = rng.standard_normal((size, size), dtype=np.float32)
    # Short directional blurs make fibre-like streaks at two orientations.
    k = max(3, size // 90) | 1
    streak_h = cv2.blur(fine, (k, 1))
    streak_v = cv2.blur(rng.standard_normal((size, size), dtype=np.float32), (1, k))
    fibre = 0.6 * streak_h + 0.6 * streak_v + 0.35 * fine
    mottle = smooth_noise(rng, size, size / 20)
    lum = 122 + 13 * fibre + 6 * mottle
    img = np.stack([lum, lum + 1.0, lum + 3.0], axis=-1)
    return img


def _wooden_floor(rng: np.random.Generator, size: int) -> np.ndarray:
    """Horizontal planks with grain, dark seams, staggered butt joints and tone variation."""
    plank_h = max(8, size // 7)
    tone = np.zeros((size, size, 3), np.float32)
    phase = np.zeros((size, size), np.float32)
    seams = np.ones((size, size), np.float32)
    base = np.array([160, 112, 70], np.float32)
    for y0 in range(0, size, plank_h):
        y1 = min(size, y0 + plank_h)
        plank_len = int(size * rng.uniform(0.55, 0.9))
        x = -int(rng.integers(0, plank_len))
        while x < size:
            xa, xb = max(0, x), min(size, x + plank_len)
            tone[y0:y1, xa:xb] = base * rng.uniform(0.72, 1.1) + rng.uniform(-7, 7, 3)
            phase[y0:y1, xa:xb] = rng.uniform(0, 2 * np.pi)
            seams[y0:y1, max(0, xb - 1) : xb + 1] = 0.55
            x += plank_len
        seams[y0] = 0.5
    ys = np.arange(size, dtype=np.float32)[:, None]
    # Grain: growth rings as sines whose phase meanders slowly along the plank, plus fibre streaks.
    meander = streak_noise(rng, size, size / 6, size / 60) * 2.2
    rings = np.sin(ys * (2 * np.pi / max(2.0, plank_h / 3.2)) + meander + phase)
    fibre = streak_noise(rng, size, size / 25, 0.6)
    shade = (1.0 + 0.045 * rings + 0.05 * fibre) * seams
    return tone * shade[..., None]


def _zigzag_carpet(rng: np.random.Generator, size: int) -> np.ndarray:
    """Two-colour blue/orange chevron carpet with fibre noise."""
    period = max(8.0, size / 5.0)
    band = period / 2.6
    ys, xs = np.mgrid[0:size, 0:size].astype(np.float32)
    tri = np.abs((xs / period) % 1.0 - 0.5) * period
    stripe = np.floor((ys + tri) / band).astype(np.int64) % 2
    blue = np.array([38, 72, 158], np.float32)
    orange = np.array([228, 128, 44], np.float32)
    img = np.where(stripe[..., None] == 1, orange, blue)
    img = cv2.GaussianBlur(img, (0, 0), max(0.6, size / 400))
    fibre = cv2.blur(rng.standard_normal((size, size), dtype=np.float32), (3, 1))
    return img * (1.0 + 0.07 * fibre[..., None])


PAPER_FLOORS = Floors(Registry.of_functions("room builder", ROOMS, globals()), 0, "room")
floor_texture = PAPER_FLOORS.texture  # cached, read-only
floor_view = PAPER_FLOORS.view
