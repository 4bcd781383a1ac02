"""The large world's new debris (suck): full-frame sprites of many small pieces."""

from __future__ import annotations

import cv2
import numpy as np

from vlmvac.sources.world.sprites import (
    Canvas,
    Sprite,
    faded,
    jitter,
    patch_points,
    pick,
    scatter,
    specks,
)
from vlmvac.sources.world.tables import palettes

DUST, HAIR, RICE, COFFEE, GLITTER, CEREAL, SAND = palettes(
    "large", "dust", "hair", "rice", "coffee grounds", "glitter", "cereal", "sand"
)


def _dust(rng: np.random.Generator, s: int) -> Sprite:
    """Soft gray fluff balls and specks, partly see-through."""
    cv = specks(rng, s, DUST, int(rng.integers(15, 35)), (0.008, 0.03), 9)
    sp = cv.sprite()
    sp.alpha = cv2.GaussianBlur(sp.alpha, (0, 0), 0.8)
    return faded(sp, 0.75)


def _hair(rng: np.random.Generator, s: int) -> Sprite:
    """A few long thin curly strands, dark or fair."""
    cv = Canvas(s)
    color = pick(rng, HAIR)
    for _ in range(int(rng.integers(3, 8))):
        n = 24
        heading = rng.uniform(0, 2 * np.pi) + np.cumsum(rng.normal(0, 0.35, n))
        step = s * rng.uniform(0.012, 0.02)
        start = rng.uniform(-0.3 * s, 0.3 * s, 2)
        pts = start + np.cumsum(np.stack([np.cos(heading), np.sin(heading)], 1) * step, axis=0)
        cv.polyline(pts, jitter(rng, color, 10), 1)
    return cv.sprite()


def _rice(rng: np.random.Generator, s: int) -> Sprite:
    """White grains: small elongated ellipses."""

    def grain(cv: Canvas, x: float, y: float, col: list[float]) -> None:
        cv.ellipse(x, y, s * 0.018, s * 0.007, rng.uniform(0, 180), col)

    return scatter(rng, s, RICE, int(rng.integers(20, 50)), (0.06, 0.12), 8, grain)


def _coffee_grounds(rng: np.random.Generator, s: int) -> Sprite:
    """Many tiny dark-brown grains."""
    cv = specks(rng, s, COFFEE, int(rng.integers(60, 140)), (0.003, 0.008), 4)
    return cv.sprite()


def _glitter(rng: np.random.Generator, s: int) -> Sprite:
    """Tiny bright metallic flakes that catch the light."""
    cv = specks(rng, s, GLITTER, int(rng.integers(40, 100)), (0.003, 0.007), 4, amount=20)
    for x, y in patch_points(rng, s, 12, 0.1):
        cv.circle(x, y, max(0.6, s * 0.004), (255, 255, 255), mask=True)
    return cv.sprite()


def _cereal(rng: np.random.Generator, s: int) -> Sprite:
    """Toasted oat rings: small tan annuli (a ring look-alike that is food)."""

    def oat_ring(cv: Canvas, x: float, y: float, col: list[float]) -> None:
        r = s * rng.uniform(0.018, 0.026)
        cv.ellipse(x, y, r * 0.7, r * 0.7, 0, col, max(1.5, r * 0.6))

    return scatter(rng, s, CEREAL, int(rng.integers(6, 16)), (0.08, 0.14), 10, oat_ring)


def _sand(rng: np.random.Generator, s: int) -> Sprite:
    """A dense drift of pale yellow grains."""
    cv = specks(rng, s, SAND, int(rng.integers(120, 220)), (0.002, 0.005), 4, (0.05, 0.09))
    return cv.sprite()
