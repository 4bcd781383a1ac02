"""Procedural floors of the large world: the paper's three rooms plus nine more.

None of them is a pretraining floor (`pretrain/floors.py`): the large world, like the paper's, is
never seen by the pretrained base. Plain floors (beige carpet, concrete, cork) sit beside
patterned ones (herringbone, hexagon tiles, persian rug, polka-dot rug) on purpose: crumbs and
sprinkles read differently on each.
"""

from __future__ import annotations

import cv2
import numpy as np

from vlmvac.registry import Registry
from vlmvac.sources.world.paper.floors import PAPER_FLOORS, ROOMS
from vlmvac.sources.world.tables import palettes
from vlmvac.sources.world.textures import (
    Floors,
    fibre_noise,
    smooth_noise,
    streak_noise,
    tile_offsets,
)

NEW_FLOORS = (
    "beige carpet",
    "dark walnut",
    "herringbone parquet",
    "hexagon tiles",
    "speckled linoleum",
    "persian rug",
    "polka dot rug",
    "cork floor",
    "polished concrete",
)
LARGE_FLOORS = ROOMS + NEW_FLOORS
FLOOR_KIND = {
    "gray carpet": "carpet",
    "wooden floor": "wood",
    "zigzag carpet": "carpet",
    "beige carpet": "carpet",
    "dark walnut": "wood",
    "herringbone parquet": "wood",
    "hexagon tiles": "tile",
    "speckled linoleum": "tile",
    "persian rug": "rug",
    "polka dot rug": "rug",
    "cork floor": "wood",
    "polished concrete": "tile",
}
FLOOR_PATTERNED = frozenset(
    {"zigzag carpet", "herringbone parquet", "hexagon tiles", "persian rug", "polka dot rug"}
)


def _beige_carpet(rng: np.random.Generator, size: int) -> np.ndarray:
    """A plain warm beige loop-pile carpet: fine fibre, faint mottling."""
    pile = 0.09 * fibre_noise(rng, size) + 0.04 * smooth_noise(rng, size, size / 25)
    return np.array([196, 176, 142], np.float32) * (1 + pile)[..., None]


def _planks(rng: np.random.Generator, size: int, base, plank_h: int) -> np.ndarray:
    """Horizontal planks of `base` colour with tone variation, seams and fine grain."""
    tone = np.zeros((size, size, 3), np.float32)
    seams = np.ones((size, size), np.float32)
    for y0 in range(0, size, plank_h):
        x = -int(rng.integers(0, size // 2))
        while x < size:
            length = int(size * rng.uniform(0.4, 0.8))
            xa, xb = max(0, x), min(size, x + length)
            tone[y0 : y0 + plank_h, xa:xb] = np.asarray(base, np.float32) * rng.uniform(0.8, 1.15)
            seams[y0 : y0 + plank_h, max(0, xb - 1) : xb + 1] = 0.6
            x += length
        seams[y0] = 0.55
    grain = streak_noise(rng, size, size / 18, 0.7)
    return tone * ((1 + 0.07 * grain) * seams)[..., None]


def _dark_walnut(rng: np.random.Generator, size: int) -> np.ndarray:
    """Narrow dark-brown walnut planks with strong grain."""
    return _planks(rng, size, (92, 60, 40), max(6, size // 10))


def _herringbone_parquet(rng: np.random.Generator, size: int) -> np.ndarray:
    """Honey oak blocks laid in a herringbone: alternating diagonal strips with seams."""
    w = max(6.0, size / 14)
    ys, xs = np.mgrid[0:size, 0:size].astype(np.float32)
    col = np.floor(xs / (2 * w))
    u = np.where(col % 2 == 0, xs + ys, xs - ys)  # the strips lean one way, then the other
    block = np.floor(u / (3 * w))
    ids = (col * 10000 + block).astype(np.int64)
    base = np.array([198, 150, 92], np.float32)
    img = base + tile_offsets(rng, ids, np.array([22, 16, 10], np.float32))
    fu = (u / (3 * w)) % 1.0
    fx = (xs / (2 * w)) % 1.0
    seam = (np.minimum(fu, 1 - fu) * 3 * w < 0.8) | (np.minimum(fx, 1 - fx) * 2 * w < 0.8)
    img *= np.where(seam, 0.6, 1.0)[..., None]
    return img * (1 + 0.05 * streak_noise(rng, size, size / 40, 0.8))[..., None]


def _hexagon_tiles(rng: np.random.Generator, size: int) -> np.ndarray:
    """Small white hexagonal tiles with dark grout."""
    r = size / 16
    ys, xs = np.mgrid[0:size, 0:size].astype(np.float32)
    # Nearest centre on a hexagonal lattice; grout where two centres are almost equally near.
    pitch_x, pitch_y = np.sqrt(3) * r, 1.5 * r
    best = np.full((size, size), np.inf, np.float32)
    second = np.full((size, size), np.inf, np.float32)
    for dy in (0, 1):
        row = np.floor(ys / pitch_y) + dy
        off = (row % 2) * pitch_x / 2
        for dx in (0, 1):
            cx = (np.floor((xs - off) / pitch_x) + dx) * pitch_x + off
            d = np.hypot(xs - cx, ys - row * pitch_y)
            second = np.where(d < best, best, np.minimum(second, d))
            best = np.minimum(best, d)
    grout = np.clip((second - best) / 1.2, 0, 1)[..., None]
    tile = np.array([232, 232, 228], np.float32) * (
        1 + 0.02 * smooth_noise(rng, size, 4)[..., None]
    )
    return np.array([70, 72, 74], np.float32) * (1 - grout) + tile * grout


def _speckled_linoleum(rng: np.random.Generator, size: int) -> np.ndarray:
    """Pale gray linoleum with small dark and light flecks (a crumb look-alike)."""
    img = np.full((size, size, 3), 184, np.float32) + np.array([0, 2, 6], np.float32)
    flecks = rng.random((size, size))
    img[flecks < 0.012] *= 0.5
    img[flecks > 0.99] = (236, 232, 220)
    img = cv2.GaussianBlur(img, (0, 0), 0.6)
    return img * (1 + 0.03 * smooth_noise(rng, size, size / 15))[..., None]


def _persian_rug(rng: np.random.Generator, size: int) -> np.ndarray:
    """A deep red rug with navy and cream medallions on a diamond lattice and an ornate motif."""
    ys, xs = np.mgrid[0:size, 0:size].astype(np.float32)
    p = size / 4
    u, v = (xs + ys) / p, (xs - ys) / p
    du, dv = np.abs(u % 1.0 - 0.5), np.abs(v % 1.0 - 0.5)
    d = du + dv
    red, navy = np.array([150, 30, 36], np.float32), np.array([32, 40, 88], np.float32)
    cream, gold = np.array([226, 206, 160], np.float32), np.array([200, 150, 60], np.float32)
    img = np.where((d < 0.34)[..., None], navy, red)
    img = np.where(((d > 0.2) & (d < 0.25))[..., None], cream, img)
    img = np.where((np.minimum(du, dv) < 0.03)[..., None], gold, img)
    img = cv2.GaussianBlur(img, (0, 0), max(0.6, size / 400))
    return img * (1 + 0.08 * fibre_noise(rng, size))[..., None]


(_DOTS,) = palettes("large", "dots")


def _polka_dot_rug(rng: np.random.Generator, size: int) -> np.ndarray:
    """A cream rug with scattered multicoloured dots (a sprinkles look-alike)."""
    img = np.zeros((size, size, 3), np.float32) + np.array([230, 222, 200], np.float32)
    for _ in range(int(size * size / 600)):
        x, y = rng.uniform(0, size, 2)
        r = size * rng.uniform(0.008, 0.02)
        cv2.circle(
            img,
            (int(x * 16), int(y * 16)),
            int(r * 16),
            _DOTS[int(rng.integers(5))],
            -1,
            cv2.LINE_AA,
            4,
        )
    return img * (1 + 0.07 * fibre_noise(rng, size))[..., None]


def _cork_floor(rng: np.random.Generator, size: int) -> np.ndarray:
    """Tan cork with dense dark granules."""
    gran = cv2.GaussianBlur(rng.standard_normal((size, size), dtype=np.float32), (0, 0), 0.9)
    gran = (gran - gran.mean()) / (gran.std() + 1e-6)
    lum = 1 + 0.14 * gran + 0.05 * smooth_noise(rng, size, size / 20)
    return np.array([184, 138, 92], np.float32) * lum[..., None]


def _polished_concrete(rng: np.random.Generator, size: int) -> np.ndarray:
    """Smooth mid-gray concrete with cloudy patches and a few fine cracks."""
    img = np.full((size, size, 3), 150, np.float32) + np.array([2, 1, 0], np.float32)
    img *= (1 + 0.06 * smooth_noise(rng, size, size / 8) + 0.02 * smooth_noise(rng, size, 1.5))[
        ..., None
    ]
    for _ in range(3):
        pts = np.cumsum(rng.normal(0, size / 30, (20, 2)), axis=0) + rng.uniform(0, size, 2)
        cv2.polylines(img, [np.round(pts).astype(np.int32)], False, (110, 110, 112), 1, cv2.LINE_AA)
    return img


# Texture streams 200+ never meet the paper's rooms (0-2), the noise bank (99) or pretraining's.
_BUILDERS = Registry.of_functions("floor builder", NEW_FLOORS, globals())
_FLOORS = Floors(_BUILDERS, 200, base=PAPER_FLOORS)
large_floor_texture = _FLOORS.texture  # cached, read-only
large_floor_view = _FLOORS.view  # cut like the paper's rooms' views
