"""Procedural floors of the pretraining world, none of them one of the three evaluation rooms."""

from __future__ import annotations

import cv2
import numpy as np

from vlmvac.registry import Registry
from vlmvac.sources.world.tables import palettes
from vlmvac.sources.world.textures import (
    Floors,
    fibre_noise,
    smooth_noise,
    tile_grid,
    tile_offsets,
)

PRETRAIN_FLOORS = (
    "ceramic tiles",
    "checkered rug",
    "striped rug",
    "marble",
    "terracotta",
    "dark slate",
    "green shag rug",
)

_AA = cv2.LINE_AA


def _ceramic_tiles(rng: np.random.Generator, size: int) -> np.ndarray:
    """Glazed pale blue-green square tiles with gray grout lines and a faint glaze mottle."""
    ids, edge = tile_grid(size, size / 5.0, stagger=False)
    base = np.array([172, 204, 206], np.float32)
    tile = base + tile_offsets(rng, ids, np.array([6, 6, 6], np.float32))
    tile *= 1.0 + 0.015 * smooth_noise(rng, size, size / 40)[..., None]
    grout = np.array([128, 130, 128], np.float32) * (1 + 0.05 * fibre_noise(rng, size)[..., None])
    half = max(1.0, size / 140)
    w = np.clip(edge - half + 0.5, 0, 1)[..., None]  # 0 in the grout, anti-aliased edge
    bevel = np.clip(edge / (3 * half), 0.9, 1.0)[..., None]  # tile edges slightly darker
    return grout * (1 - w) + tile * bevel * w


def _checkered_rug(rng: np.random.Generator, size: int) -> np.ndarray:
    """A burgundy and cream checkerboard rug with woven fibre texture."""
    pitch = size / 8.0
    ys, xs = np.mgrid[0:size, 0:size].astype(np.float32)
    check = ((np.floor(xs / pitch) + np.floor(ys / pitch)) % 2).astype(np.float32)[..., None]
    dark, light = np.array([128, 34, 46], np.float32), np.array([222, 206, 172], np.float32)
    img = cv2.GaussianBlur(dark * (1 - check) + light * check, (0, 0), max(0.7, size / 300))
    return img * (1 + 0.06 * fibre_noise(rng, size)[..., None])


(_STRIPES,) = palettes("pretrain", "stripes")


def _striped_rug(rng: np.random.Generator, size: int) -> np.ndarray:
    """Straight horizontal bands of teal, mustard, cream, charcoal and dusty pink, woven."""
    rows = np.zeros((size, 3), np.float32)
    y, last = 0, -1
    while y < size:
        k = int(rng.integers(len(_STRIPES) - 1))
        k = k + 1 if k >= last else k  # never the same colour twice in a row
        h = int(rng.uniform(size / 40, size / 10))
        rows[y : y + h] = _STRIPES[k]
        y, last = y + h, k
    img = np.repeat(rows[:, None], size, axis=1)
    img = cv2.GaussianBlur(img, (0, 0), max(0.7, size / 300))
    return img * (1 + 0.07 * fibre_noise(rng, size)[..., None])


def _vein(rng: np.random.Generator, size: int, ang: float) -> np.ndarray:
    """A meandering crack across the texture in about direction `ang`, as (N, 2) points."""
    n = 40
    heading = ang + np.cumsum(rng.normal(0, 0.22, n)) * 0.5
    step = size * 1.5 / n
    start = rng.uniform(0, size, 2) - np.array([np.cos(ang), np.sin(ang)]) * size * 0.75
    return start + np.cumsum(np.stack([np.cos(heading), np.sin(heading)], 1) * step, axis=0)


def _marble(rng: np.random.Generator, size: int) -> np.ndarray:
    """White marble slabs with cloudy gray drifts, thin branching veins and faint seams."""
    dark = np.zeros((size, size), np.float32)
    ang = rng.uniform(0.3, 1.2)
    for _ in range(int(rng.integers(5, 8))):
        pts = _vein(rng, size, ang + rng.normal(0, 0.25))
        cv2.polylines(dark, [np.round(pts * 16).astype(np.int32)], False, 1.0, 1, _AA, 4)
        for _b in range(int(rng.integers(0, 3))):  # a branch leaving the vein at a random point
            k = int(rng.integers(5, 30))
            b = _vein(rng, size, ang + rng.choice([-1, 1]) * rng.uniform(0.4, 0.9))[:12]
            b = b - b[0] + pts[k]
            cv2.polylines(dark, [np.round(b * 16).astype(np.int32)], False, 0.6, 1, _AA, 4)
    halo = cv2.GaussianBlur(dark, (0, 0), max(1.5, size / 80))
    cloud = np.clip(smooth_noise(rng, size, size / 10), 0, None)
    amount = np.clip(0.3 * dark + 1.3 * halo + 0.15 * cloud, 0, 0.7)[..., None]
    base = np.array([234, 232, 227], np.float32)
    base = base * (1 + 0.015 * smooth_noise(rng, size, size / 20)[..., None])
    img = base * (1 - amount) + np.array([112, 114, 124], np.float32) * amount
    _, edge = tile_grid(size, size / 2.0, stagger=False)
    return img * np.where(edge < 0.8, 0.85, 1.0)[..., None]


def _terracotta(rng: np.random.Generator, size: int) -> np.ndarray:
    """Red-orange fired-clay tiles in a staggered grid, mottled, with wide pale grout."""
    ids, edge = tile_grid(size, size / 6.0, stagger=True)
    base = np.array([180, 84, 52], np.float32)
    tile = base + tile_offsets(rng, ids, np.array([18, 10, 6], np.float32))
    mottle = 0.07 * smooth_noise(rng, size, size / 60) + 0.04 * smooth_noise(rng, size, 1.0)
    tile *= 1 + mottle[..., None]
    grout = np.array([206, 196, 178], np.float32) * (1 + 0.05 * fibre_noise(rng, size)[..., None])
    half = max(1.5, size / 90)
    w = np.clip(edge - half + 0.5, 0, 1)[..., None]
    return grout * (1 - w) + tile * w


def _dark_slate(rng: np.random.Generator, size: int) -> np.ndarray:
    """Charcoal blue-gray slate slabs of random lengths, with cleft-rough surfaces and dark joints."""
    slab_h = max(8, size // 4)
    tone = np.zeros((size, size, 3), np.float32)
    joints = np.ones((size, size), np.float32)
    base = np.array([64, 68, 76], np.float32)
    for y0 in range(0, size, slab_h):
        y1 = min(size, y0 + slab_h)
        x = -int(rng.integers(0, slab_h))
        while x < size:
            length = int(slab_h * rng.uniform(1.0, 2.2))
            xa, xb = max(0, x), min(size, x + length)
            tone[y0:y1, xa:xb] = base * rng.uniform(0.8, 1.18) + rng.uniform(-4, 4, 3)
            joints[y0:y1, max(0, xb - 1) : xb + 1] = 0.5
            x += length
        joints[y0 : y0 + 2] = 0.5
    # Cleft surface: layered streaks plus blotches of lighter and darker stone.
    layers = cv2.GaussianBlur(
        rng.standard_normal((size, size), dtype=np.float32), (0, 0), sigmaX=size / 30, sigmaY=1.0
    )
    layers = (layers - layers.mean()) / (layers.std() + 1e-6)
    rough = 0.06 * layers + 0.07 * smooth_noise(rng, size, size / 25)
    rough += 0.05 * rng.standard_normal((size, size), dtype=np.float32)
    return tone * ((1 + rough) * joints)[..., None]


def _green_shag_rug(rng: np.random.Generator, size: int) -> np.ndarray:
    """A deep moss-green shag rug: coarse tufts of light and dark pile."""
    tufts = cv2.GaussianBlur(rng.standard_normal((size, size), dtype=np.float32), (0, 0), 1.2)
    tufts = (tufts - tufts.mean()) / (tufts.std() + 1e-6)
    pile = (
        0.16 * tufts + 0.08 * fibre_noise(rng, size, 5) + 0.06 * smooth_noise(rng, size, size / 12)
    )
    base = np.array([62, 104, 52], np.float32)
    return base * (1 + pile)[..., None]


# Texture streams 100+ never meet the evaluation rooms' (0-2) or the sensor noise bank's (99).
_FLOORS = Floors(Registry.of_functions("floor builder", PRETRAIN_FLOORS, globals()), 100)
pretrain_floor_texture = _FLOORS.texture  # cached, read-only
pretrain_floor_view = _FLOORS.view  # cut like the evaluation rooms' views
