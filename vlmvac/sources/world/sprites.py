"""Drawing items: the Sprite, the Canvas it is drawn on, and the primitives every world's items share.

An item is a drawer `(rng, frame side) -> Sprite`: an RGB layer and an alpha mask, drawn on a
Canvas with sub-pixel anti-aliased shapes and placed in the frame by `render`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TypeVar

import cv2
import numpy as np

from vlmvac.sources.world.tables import palettes

SHIFT = 4  # cv2 drawing with 4 fractional bits: sub-pixel shapes stay smooth at 96 px
ONE = 1 << SHIFT
AA = cv2.LINE_AA

Color = Sequence[float]  # RGB, 0..255
T = TypeVar("T")


@dataclass
class Sprite:
    """One drawn instance: float32 RGB layer and alpha in [0, 1], pasted with its corner at (x0, y0)."""

    layer: np.ndarray
    alpha: np.ndarray
    x0: int = 0
    y0: int = 0


Drawer = Callable[[np.random.Generator, int], Sprite]  # (rng, frame side) -> one drawn instance


class Canvas:
    """A square drawing surface: every shape goes into the colour layer and, by default, the mask."""

    def __init__(self, side: int) -> None:
        self.side = side
        self.c = side / 2.0
        self.layer = np.zeros((side, side, 3), np.uint8)
        self.mask = np.zeros((side, side), np.uint8)

    def point(self, x: float, y: float) -> tuple[int, int]:
        return int(round((self.c + x) * ONE)), int(round((self.c + y) * ONE))

    def poly(self, pts: np.ndarray, color, mask: bool = True) -> None:
        """Filled polygon; pts are (N, 2) offsets from the canvas centre."""
        p = np.round((np.asarray(pts, np.float64) + self.c) * ONE).astype(np.int32)
        cv2.fillPoly(self.layer, [p], clamp_color(color), AA, SHIFT)
        if mask:
            cv2.fillPoly(self.mask, [p], 255, AA, SHIFT)

    def ellipse(self, x, y, ax, ay, angle, color, thick: float = -1, mask=True, arc=(0, 360)):
        """Filled (thick < 0) or outlined ellipse centred at offset (x, y)."""
        axes = (max(1, int(round(ax * ONE))), max(1, int(round(ay * ONE))))
        t = -1 if thick < 0 else max(1, int(round(thick)))
        args = (self.point(x, y), axes, float(angle), float(arc[0]), float(arc[1]))
        cv2.ellipse(self.layer, *args, clamp_color(color), t, AA, SHIFT)
        if mask:
            cv2.ellipse(self.mask, *args, 255, t, AA, SHIFT)

    def circle(self, x, y, r, color, mask=True) -> None:
        """Filled circle."""
        self.ellipse(x, y, r, r, 0, color, mask=mask)

    def line(self, x1, y1, x2, y2, color, thick: float, mask=True) -> None:
        """A line with round caps."""
        t = max(1, int(round(thick)))
        a, b = self.point(x1, y1), self.point(x2, y2)
        cv2.line(self.layer, a, b, clamp_color(color), t, AA, SHIFT)
        if mask:
            cv2.line(self.mask, a, b, 255, t, AA, SHIFT)

    def polyline(self, pts: np.ndarray, color, thick: float, mask=True) -> None:
        """An open polyline."""
        p = np.round((np.asarray(pts, np.float64) + self.c) * ONE).astype(np.int32)
        t = max(1, int(round(thick)))
        cv2.polylines(self.layer, [p], False, clamp_color(color), t, AA, SHIFT)
        if mask:
            cv2.polylines(self.mask, [p], False, 255, t, AA, SHIFT)

    def sprite(self, soft: float = 0.0) -> Sprite:
        """The canvas as a Sprite; `soft` darkens the rim a little so soft objects look rounded."""
        layer = self.layer.astype(np.float32)
        alpha = self.mask.astype(np.float32) * (1 / 255)
        if soft > 0:
            sigma = max(0.8, self.side / 24)
            body = cv2.GaussianBlur(alpha, (0, 0), sigma)
            layer *= (1 - soft + soft * np.minimum(1.0, body * 1.6))[..., None]
        return Sprite(layer, alpha)


def clamp_color(c: Color) -> tuple[float, float, float]:
    """The colour as three floats clipped to 0..255, as cv2 drawing takes it."""
    return tuple(float(min(255, max(0, v))) for v in c)


def shade(color: Color, k: float) -> tuple[float, ...]:
    """The colour scaled by k: darker below 1, lighter above."""
    return tuple(v * k for v in color)


def jitter(rng: np.random.Generator, color: Color, amount: float = 12.0) -> tuple[float, ...]:
    """The colour with each channel moved by up to +-amount."""
    return tuple(float(v) for v in np.asarray(color, float) + rng.uniform(-amount, amount, 3))


def pick(rng: np.random.Generator, options: Sequence[T]) -> T:
    """One of the options, drawn uniformly."""
    return options[int(rng.integers(len(options)))]


def arc_points(cx: float, cy: float, r: float, a0: float, a1: float, n: int = 10) -> np.ndarray:
    """n (x, y) points on a circle arc from angle a0 to a1 (degrees)."""
    t = np.radians(np.linspace(a0, a1, n))
    return np.stack([cx + r * np.cos(t), cy + r * np.sin(t)], axis=1)


def side_for(extent: float) -> int:
    """The canvas side that holds an item of this extent at any rotation."""
    return int(np.ceil(extent * 1.5)) + 6


def rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """The four corners of an axis-aligned rectangle, as a polygon."""
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def rotate(sprite: Sprite, angle: float) -> Sprite:
    """The sprite rotated about its centre (canvas size kept)."""
    h, w = sprite.alpha.shape
    m = cv2.getRotationMatrix2D((w / 2 - 0.5, h / 2 - 0.5), float(angle), 1.0)
    layer = cv2.warpAffine(sprite.layer, m, (w, h), flags=cv2.INTER_LINEAR)
    alpha = cv2.warpAffine(sprite.alpha, m, (w, h), flags=cv2.INTER_LINEAR)
    return Sprite(layer, alpha)


def faded(sp: Sprite, k: float) -> Sprite:
    """The sprite with its alpha scaled by k: the floor shows through."""
    sp.alpha *= np.float32(k)
    return sp


def hole(cv: Canvas, x: float, y: float, r: float) -> None:
    """Erase a disc from colour and mask, so the floor shows through."""
    p, rr = cv.point(x, y), max(1, int(round(r * ONE)))
    cv2.circle(cv.layer, p, rr, (0, 0, 0), -1, AA, SHIFT)
    cv2.circle(cv.mask, p, rr, 0, -1, AA, SHIFT)


def hole_poly(cv: Canvas, pts: np.ndarray) -> None:
    """Erase a polygon from colour and mask."""
    p = np.round((np.asarray(pts, np.float64) + cv.c) * ONE).astype(np.int32)
    cv2.fillPoly(cv.layer, [p], (0, 0, 0), AA, SHIFT)
    cv2.fillPoly(cv.mask, [p], 0, AA, SHIFT)


def cylinder(cv: Canvas, x0: float, x1: float, w: float, color, mask: bool = True) -> None:
    """A cylinder lying along x from x0 to x1, of width w, shaded across y with a specular band."""
    strips = 7
    for k in range(strips):
        a, b = -w / 2 + k * w / strips, -w / 2 + (k + 1.05) * w / strips
        y = (k + 0.5) / strips * 2 - 1
        lum = 0.6 + 0.5 * np.sqrt(max(0.0, 1 - y * y)) + (0.35 if abs(y + 0.4) < 0.15 else 0.0)
        cv.poly(rect(x0, a, x1, b), shade(color, lum), mask=mask)


# Metal palettes of rings, coins, keys and more.
GOLD, SILVER = palettes("shared", "gold", "silver")


# ---- debris: many small pieces in one or two patches on a frame-sized canvas ----


def patch_points(rng: np.random.Generator, s: int, n: int, spread: float) -> np.ndarray:
    """n piece centres around one or two patch centres, `spread` frame sides apart."""
    centres = rng.uniform(-0.28 * s, 0.28 * s, (int(rng.integers(1, 3)), 2))
    which = rng.integers(0, len(centres), n)
    return centres[which] + rng.standard_normal((n, 2)) * spread * s


def colours(
    rng: np.random.Generator, palette: Sequence[Color], n: int, amount: float
) -> np.ndarray:
    """n colours drawn from the palette, each jittered by up to +-amount."""
    pal = np.asarray(palette, np.float64)
    return np.clip(pal[rng.integers(0, len(pal), n)] + rng.uniform(-amount, amount, (n, 3)), 0, 255)


def specks(
    rng: np.random.Generator,
    s: int,
    palette: Sequence[Color],
    n: int,
    radius: tuple[float, float],
    k: int = 5,
    spread: tuple[float, float] = (0.06, 0.12),
    amount: float = 12.0,
    lobes: tuple[float, float] = (0.6, 1.3),
) -> Canvas:
    """n irregular k-gons (radius and spread ranges in frame sides, each vertex `lobes` times its
    radius), of the palette's colours jittered by +-amount, in one or two patches on a full canvas."""
    cv = Canvas(s)
    centres = patch_points(rng, s, n, rng.uniform(*spread))
    r = s * rng.uniform(*radius, (n, 1))
    ang = np.sort(rng.uniform(0, 2 * np.pi, (n, k)), axis=1)
    rad = r * rng.uniform(*lobes, (n, k))
    pts = centres[:, None, :] + np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=-1)
    polys = list(np.round((pts + cv.c) * ONE).astype(np.int32))
    for p, col in zip(polys, colours(rng, palette, n, amount).tolist(), strict=True):
        cv2.fillPoly(cv.layer, [p], col, AA, SHIFT)
    cv2.fillPoly(cv.mask, polys, 255, AA, SHIFT)
    return cv


def scatter(
    rng: np.random.Generator,
    s: int,
    palette: Sequence[Color],
    n: int,
    spread: tuple[float, float],
    amount: float,
    piece: Callable[[Canvas, float, float, list[float]], None],
) -> Sprite:
    """n pieces, each drawn by `piece(canvas, x, y, colour)`, at patch points (`spread` a range)
    in the palette's colours jittered by +-amount, on a full canvas."""
    cv = Canvas(s)
    points = patch_points(rng, s, n, rng.uniform(*spread))
    for (x, y), col in zip(points, colours(rng, palette, n, amount).tolist(), strict=True):
        piece(cv, x, y, col)
    return cv.sprite()
