"""The paper's 12 floor categories, drawn with OpenCV as small RGB sprites with an alpha mask."""

from __future__ import annotations

import cv2
import numpy as np

from vlmvac.registry import Registry
from vlmvac.sources.world.sprites import (
    AA,
    GOLD,
    ONE,
    SHIFT,
    SILVER,
    Canvas,
    Drawer,
    Sprite,
    arc_points,
    clamp_color,
    colours,
    jitter,
    patch_points,
    pick,
    rect,
    shade,
    side_for,
    specks,
)
from vlmvac.sources.world.tables import palettes

COMMON = ("crumbs", "NONE", "sprinkles")
CATEGORIES = (
    "crumbs",
    "sprinkles",
    "NONE",
    "pet feces",
    "ring",
    "chair leg",
    "socks",
    "puzzle piece",
    "paperclip",
    "USB drive",
    "nails",
    "lego",
)
SUCK_CATEGORIES = ("crumbs", "sprinkles", "NONE")
ACTION = {c: ("suck" if c in SUCK_CATEGORIES else "avoid") for c in CATEGORIES}
LEGO, SOCK, CRUMB, SPRINKLE = palettes("paper", "lego", "sock", "crumb", "sprinkle")


# ---- avoid items: each drawer gets the size L of the item's longest side in pixels ----


def _ring(rng: np.random.Generator, s: int) -> Sprite:
    """A gold or silver annulus, slightly foreshortened, with a highlight and sometimes a stone."""
    d = s * rng.uniform(0.07, 0.115)
    cv = Canvas(side_for(d))
    metal = jitter(rng, pick(rng, GOLD if rng.random() < 0.6 else SILVER), 8)
    r, sq = d / 2, rng.uniform(0.72, 1.0)
    band = max(1.6, r * rng.uniform(0.28, 0.4))
    rm = r - band / 2
    cv.ellipse(0, 0, rm, rm * sq, 0, shade(metal, 0.62), band)
    cv.ellipse(0, 0, rm, rm * sq, 0, metal, band * 0.7, mask=False)
    cv.ellipse(0, 0, rm, rm * sq, 0, shade(metal, 1.25), band * 0.35, mask=False, arc=(190, 290))
    if rng.random() < 0.4:
        gem = pick(rng, [(235, 240, 255), (200, 40, 60), (60, 90, 220), (40, 170, 90)])
        cv.circle(0, -rm * sq, band * 0.75, shade(metal, 0.7))
        cv.circle(0, -rm * sq, band * 0.55, gem)
        cv.circle(-band * 0.15, -rm * sq - band * 0.15, band * 0.2, (255, 255, 255), mask=False)
    return cv.sprite()


def _nails(rng: np.random.Generator, s: int) -> Sprite:
    """A thin gray shaft with a flat head and a pointed tip."""
    length = s * rng.uniform(0.14, 0.24)
    cv = Canvas(side_for(length))
    steel = jitter(rng, pick(rng, [(150, 150, 156), (120, 122, 128), (168, 160, 150)]), 8)
    t = max(1.4, s * rng.uniform(0.014, 0.02))
    x0, x1 = -length / 2, length / 2
    cv.poly(
        np.array([[x0, -t / 2], [x1 - 2 * t, -t / 2], [x1, 0], [x1 - 2 * t, t / 2], [x0, t / 2]]),
        shade(steel, 0.8),
    )
    cv.line(x0, -t * 0.15, x1 - 2.5 * t, -t * 0.15, shade(steel, 1.3), max(1, t * 0.35), mask=False)
    cv.ellipse(x0, 0, t * 0.75, t * 1.6, 0, shade(steel, 0.7))
    cv.ellipse(x0 - t * 0.15, -t * 0.3, t * 0.35, t * 0.8, 0, shade(steel, 1.25), mask=False)
    return cv.sprite()


def _paperclip(rng: np.random.Generator, s: int) -> Sprite:
    """A Gem-style bent wire loop, silver or plastic coated."""
    length = s * rng.uniform(0.11, 0.17)
    cv = Canvas(side_for(length))
    color = jitter(
        rng, pick(rng, SILVER + [(200, 50, 50), (60, 100, 210), (60, 170, 80), (230, 200, 40)]), 8
    )
    # Unit path (x along the clip, y across): inner leg, inner bend, middle leg, outer bend, outer leg.
    w = 0.32
    path = np.concatenate(
        [
            [[0.18, 0.5 * w]],
            arc_points(0.78, 0.1 * w, 0.4 * w, 90, -90),
            arc_points(0.08, 0.0, 0.5 * w, 270, 90),
            arc_points(0.86, 0.0, 0.5 * w, 90, -90),
            [[0.30, -0.5 * w]],
        ]
    )
    path = (path - [0.5, 0.0]) * length / 1.1
    t = max(1.2, s * rng.uniform(0.011, 0.016))
    cv.polyline(path, shade(color, 0.8), t)
    cv.polyline(path - [0, t * 0.2], shade(color, 1.15), max(1, t * 0.45), mask=False)
    return cv.sprite()


def _usb_drive(rng: np.random.Generator, s: int) -> Sprite:
    """A small plastic body with a metal plug and its two contact holes."""
    length = s * rng.uniform(0.13, 0.2)
    cv = Canvas(side_for(length))
    body = jitter(
        rng, pick(rng, [(30, 30, 34), (40, 70, 170), (180, 30, 40), (225, 225, 230), (90, 90, 96)])
    )
    metal = jitter(rng, (188, 190, 198), 6)
    bw, pl = length * rng.uniform(0.32, 0.42), length * 0.3
    bx0, bx1 = -length / 2, length / 2 - pl
    cv.poly(rect(bx0, -bw / 2, bx1, bw / 2), body)
    cv.poly(
        rect(bx0, -bw / 2, bx1, -bw / 4),
        shade(body, 1.35) if sum(body) < 500 else shade(body, 1.05),
        mask=False,
    )
    cv.line(bx0 + bw * 0.1, bw / 2, bx1, bw / 2, shade(body, 0.6), max(1, bw * 0.08), mask=False)
    pw = bw * 0.72
    cv.poly(rect(bx1, -pw / 2, length / 2, pw / 2), metal)
    cv.poly(rect(bx1, -pw / 2, length / 2, -pw / 4), shade(metal, 1.15), mask=False)
    hs = pw * 0.22
    for cy in (-pw * 0.2, pw * 0.2):
        cx = bx1 + pl * 0.55
        cv.poly(rect(cx - hs / 2, cy - hs / 2, cx + hs / 2, cy + hs / 2), (40, 40, 45), mask=False)
    if rng.random() < 0.5:
        cv.circle(bx0 + bw * 0.25, 0, bw * 0.13, shade(body, 0.4), mask=False)
    return cv.sprite()


def _lego(rng: np.random.Generator, s: int) -> Sprite:
    """A coloured brick seen from above: studs with highlights, a darker side face."""
    nx, ny = pick(rng, [(4, 2), (2, 2), (3, 2), (2, 1), (4, 1), (3, 1)])
    pitch = s * rng.uniform(0.028, 0.04)
    w, h = nx * pitch, ny * pitch
    cv = Canvas(side_for(max(w, h) * 1.2))
    color = jitter(rng, pick(rng, LEGO), 10)
    side = pitch * 0.35
    cv.poly(rect(-w / 2, -h / 2, w / 2 + side, h / 2 + side), shade(color, 0.55))
    cv.poly(rect(-w / 2, -h / 2, w / 2, h / 2), color)
    for i in range(nx):
        for j in range(ny):
            x, y = -w / 2 + (i + 0.5) * pitch, -h / 2 + (j + 0.5) * pitch
            cv.circle(
                x + pitch * 0.06, y + pitch * 0.06, pitch * 0.32, shade(color, 0.65), mask=False
            )
            cv.circle(x, y, pitch * 0.3, shade(color, 1.12), mask=False)
            cv.circle(x - pitch * 0.1, y - pitch * 0.1, pitch * 0.1, shade(color, 1.45), mask=False)
    return cv.sprite()


def _puzzle_piece(rng: np.random.Generator, s: int) -> Sprite:
    """A square body with knobs and sockets, a printed colour pattern and a cardboard edge."""
    size = s * rng.uniform(0.085, 0.13)
    cv = Canvas(side_for(size * 1.7))
    base = rng.uniform(40, 230, 3)
    half, knob = size / 2, size * 0.17
    cv.poly(rect(-half, -half, half, half), clamp_color(base * 0.7))
    sides = [(0, -1), (1, 0), (0, 1), (-1, 0)]
    kinds = rng.integers(0, 3, 4)  # 0 flat, 1 knob out, 2 socket in
    if not (kinds == 1).any():
        kinds[int(rng.integers(4))] = 1

    def knobs(r: float, color, mask: bool = True) -> None:
        for (dx, dy), k in zip(sides, kinds, strict=True):
            if k == 1:
                cv.circle(dx * (half + knob * 0.7), dy * (half + knob * 0.7), r, color, mask)

    knobs(knob * 1.05, clamp_color(base * 0.7))
    inner = base * 1.0
    cv.poly(rect(-half + 1, -half + 1, half - 1, half - 1), clamp_color(inner), mask=False)
    knobs(knob * 0.85, clamp_color(inner), mask=False)
    # A patch of the printed picture: one or two soft colour areas.
    for _ in range(int(rng.integers(1, 3))):
        blob = np.clip(base + rng.uniform(-70, 70, 3), 0, 255)
        x, y = rng.uniform(-half, half, 2)
        cv.ellipse(
            x,
            y,
            *rng.uniform(size * 0.25, size * 0.5, 2),
            rng.uniform(0, 180),
            clamp_color(blob),
            mask=False,
        )
    for (dx, dy), k in zip(sides, kinds, strict=True):
        if k == 2:  # a socket: erase a disc from both layer and mask
            p, r = cv.point(dx * (half - knob * 0.7), dy * (half - knob * 0.7)), int(knob * ONE)
            cv2.circle(cv.layer, p, r, (0, 0, 0), -1, AA, SHIFT)
            cv2.circle(cv.mask, p, r, 0, -1, AA, SHIFT)
    sp = cv.sprite()
    # Pattern blobs spill past the outline harmlessly (alpha is 0 there); darken the cut edge.
    edge = cv2.erode(cv.mask, np.ones((3, 3), np.uint8))
    sp.layer[(cv.mask > 0) & (edge < 128)] *= 0.55
    return sp


def _socks(rng: np.random.Generator, s: int) -> Sprite:
    """A soft L-shaped sock with a cuff band, sometimes striped."""
    length = s * rng.uniform(0.15, 0.22)
    cv = Canvas(side_for(length))
    color = jitter(rng, pick(rng, SOCK), 10)
    w = length * rng.uniform(0.3, 0.36)
    top, heel = (-length * 0.12, -length * 0.5 + w / 2), (-length * 0.12, length * 0.12)
    toe = (length * 0.5 - w / 2, length * 0.3)
    cv.line(*top, *heel, color, w)
    cv.line(*heel, *toe, color, w * 0.95)
    cuff = shade(color, 0.8) if rng.random() < 0.6 else jitter(rng, pick(rng, SOCK), 10)
    band = np.array([[-w / 2, 0], [w / 2, 0], [w / 2, w * 0.45], [-w / 2, w * 0.45]]) + top
    cv.poly(band - [0, w / 2], cuff, mask=False)
    if rng.random() < 0.4:
        stripe = jitter(rng, pick(rng, SOCK), 10)
        for k in (0.35, 0.6):
            y = top[1] + (heel[1] - top[1]) * k
            cv.line(
                top[0] - w * 0.35, y, top[0] + w * 0.35, y, stripe, max(1, w * 0.18), mask=False
            )
    cv.ellipse(*toe, w * 0.3, w * 0.35, 0, shade(color, 0.85), mask=False)
    return cv.sprite(soft=0.35)


def _pet_feces(rng: np.random.Generator, s: int) -> Sprite:
    """A brown lumpy coil: a bent log of overlapping lumps, darker creases, a moist sheen."""
    length = s * rng.uniform(0.12, 0.2)
    cv = Canvas(side_for(length))
    brown = jitter(rng, pick(rng, [(92, 58, 28), (110, 70, 35), (75, 48, 25)]), 8)
    n = int(rng.integers(5, 9))
    bend = rng.uniform(0.4, 1.4) * rng.choice([-1, 1])
    t = np.linspace(-1, 1, n)
    xs = np.sin(t * bend) / max(np.sin(abs(bend)), 1e-3) * length * 0.38
    ys = (np.cos(t * bend) - np.cos(bend)) * length * 0.25
    for i in range(n):
        r = length * rng.uniform(0.11, 0.2) * (1 - 0.3 * abs(t[i]))
        ang = np.degrees(
            np.arctan2(
                ys[min(i + 1, n - 1)] - ys[max(i - 1, 0)], xs[min(i + 1, n - 1)] - xs[max(i - 1, 0)]
            )
        )
        cv.ellipse(xs[i], ys[i], r * 1.3, r, ang, shade(brown, 0.75))
        cv.ellipse(
            xs[i], ys[i], r * 1.1, r * 0.8, ang, shade(brown, 0.9 + 0.12 * (i % 2)), mask=False
        )
    for i in rng.choice(n, size=min(n, 3), replace=False):
        cv.ellipse(
            xs[i] - 1, ys[i] - 1, length * 0.05, length * 0.025, 30, shade(brown, 1.3), mask=False
        )
    return cv.sprite(soft=0.4)


def _chair_leg(rng: np.random.Generator, s: int) -> Sprite:
    """A dark thick cylinder standing near an edge and running out of view; a full-frame sprite."""
    cv = Canvas(s)
    w = s * rng.uniform(0.1, 0.17)
    edge = int(rng.integers(4))
    depth = s * rng.uniform(0.2, 0.42)
    along = s * rng.uniform(0.2, 0.8)
    # Foot position (offset from centre) and direction towards the chosen edge.
    out = [(0.0, -1.0), (1.0, 0.0), (0.0, 1.0), (-1.0, 0.0)][edge]
    foot = np.array(
        [along - s / 2 if out[0] == 0 else out[0] * (s / 2 - depth),
         along - s / 2 if out[1] == 0 else out[1] * (s / 2 - depth)]
    )  # fmt: skip
    ang = np.arctan2(out[1], out[0]) + rng.uniform(-0.4, 0.4)
    u = np.array([np.cos(ang), np.sin(ang)])
    n = np.array([-u[1], u[0]])
    far = foot + u * s * 0.9
    base = jitter(rng, pick(rng, [(62, 40, 26), (38, 38, 42), (85, 58, 38), (28, 24, 22)]), 6)
    strips = 9
    for k in range(strips):
        a, b = -w / 2 + k * w / strips, -w / 2 + (k + 1.05) * w / strips
        x = (k + 0.5) / strips * 2 - 1
        lum = 0.55 + 0.6 * np.sqrt(max(0.0, 1 - x * x)) + (0.5 if abs(x + 0.35) < 0.12 else 0.0)
        cv.poly(np.array([foot + n * a, foot + n * b, far + n * b, far + n * a]), shade(base, lum))
    cv.ellipse(*foot, w / 2, w * 0.22, np.degrees(ang) + 90, shade(base, 0.5))
    cv.ellipse(
        *(foot - u * w * 0.05),
        w / 2 * 0.9,
        w * 0.16,
        np.degrees(ang) + 90,
        (70, 68, 66),
        mask=False,
    )
    return cv.sprite()


# ---- suck categories: full-frame sprites ----


def _crumbs(rng: np.random.Generator, s: int) -> Sprite:
    """Many small irregular tan specks in one or two patches."""
    n = int(rng.integers(25, 70))
    return specks(rng, s, CRUMB, n, (0.006, 0.016), amount=15, lobes=(0.5, 1.3)).sprite()


def _sprinkles(rng: np.random.Generator, s: int) -> Sprite:
    """Many tiny multicoloured short rods."""
    cv = Canvas(s)
    n = int(rng.integers(25, 70))
    t = max(2, int(round(s * 0.014)))
    centres = patch_points(rng, s, n, rng.uniform(0.07, 0.13))
    half = s * rng.uniform(0.016, 0.026, (n, 1))
    a = rng.uniform(0, np.pi, (n, 1))
    d = np.concatenate([np.cos(a), np.sin(a)], axis=1) * half
    ends = np.round((np.stack([centres - d, centres + d], axis=1) + cv.c) * ONE).astype(np.int32)
    for (p, q), col in zip(ends.tolist(), colours(rng, SPRINKLE, n, 10).tolist(), strict=True):
        cv2.line(cv.layer, p, q, col, t, AA, SHIFT)
    cv2.polylines(cv.mask, list(ends), False, 255, t, AA, SHIFT)
    return cv.sprite()


def _none(rng: np.random.Generator, s: int) -> Sprite:
    """A clean floor: nothing drawn."""
    return Sprite(np.zeros((s, s, 3), np.float32), np.zeros((s, s), np.float32))


DRAWERS: Registry[Drawer] = Registry.of_functions("paper-world drawer", CATEGORIES, globals())
FULL_FRAME = frozenset(
    {"crumbs", "sprinkles", "NONE", "chair leg"}
)  # drawn on a frame-sized canvas
