"""Objects of the pretraining world, none of them one of the paper's 12 categories, drawn like them."""

from __future__ import annotations

import numpy as np

from vlmvac.registry import Registry
from vlmvac.sources.world.sprites import (
    GOLD,
    SILVER,
    Canvas,
    Drawer,
    Sprite,
    arc_points,
    cylinder,
    hole,
    hole_poly,
    jitter,
    pick,
    rect,
    shade,
    side_for,
)
from vlmvac.sources.world.tables import palettes

PRETRAIN_CATEGORIES = (
    "coin",
    "key",
    "battery",
    "pen",
    "button",
    "leaf",
    "bottle cap",
    "rubber band",
    "toy car",
    "cable",
    "hair clip",
    "dice",
)

# BATTERY holds (body, end band) pairs, DICE (body, pips) pairs.
COPPER, PLASTIC, BATTERY, BUTTON, LEAF, RUBBER, DICE = palettes(
    "pretrain", "copper", "plastic", "battery", "button", "leaf", "rubber", "dice"
)


def _coin(rng: np.random.Generator, s: int) -> Sprite:
    """A solid metal disc: dark edge, raised rim, an embossed relief and a highlight."""
    d = s * rng.uniform(0.055, 0.085)
    cv = Canvas(side_for(d))
    metal = jitter(rng, pick(rng, GOLD + SILVER + COPPER), 8)
    r, sq = d / 2, rng.uniform(0.86, 1.0)
    cv.ellipse(0, 0, r, r * sq, 0, shade(metal, 0.6))
    cv.ellipse(0, 0, r * 0.9, r * 0.9 * sq, 0, metal, mask=False)
    cv.ellipse(0, 0, r * 0.74, r * 0.74 * sq, 0, shade(metal, 0.82), max(1, r * 0.1), mask=False)
    tilt = rng.uniform(-30, 30)
    cv.ellipse(r * 0.05, 0, r * 0.32, r * 0.44 * sq, tilt, shade(metal, 0.88), mask=False)
    cv.ellipse(-r * 0.4, -r * 0.35 * sq, r * 0.28, r * 0.14, -45, shade(metal, 1.3), mask=False)
    return cv.sprite()


def _key(rng: np.random.Generator, s: int) -> Sprite:
    """A flat key: a round bow with a hole (sometimes a plastic cover), a shaft and jagged bitting."""
    length = s * rng.uniform(0.13, 0.19)
    cv = Canvas(side_for(length))
    metal = jitter(rng, pick(rng, GOLD[:2] + SILVER), 8)
    bow_r = length * rng.uniform(0.17, 0.22)
    xb = -length / 2 + bow_r
    sw = length * 0.1
    cv.poly(rect(xb, -sw / 2, length / 2, sw / 2), shade(metal, 0.85))
    n = int(rng.integers(3, 6))
    xs = np.linspace(xb + bow_r * 1.4, length / 2 - sw * 0.4, n + 1)
    teeth = [[xs[0], sw / 2 - 0.5]]
    for i in range(n):
        teeth += [
            [(xs[i] + xs[i + 1]) / 2, sw / 2 + rng.uniform(0.5, 1.4) * sw],
            [xs[i + 1], sw / 2],
        ]
    teeth += [[xs[-1], sw / 2 - 0.5]]
    cv.poly(np.array(teeth), shade(metal, 0.78))
    cv.line(xb + bow_r, -sw * 0.15, length / 2 - sw, -sw * 0.15, shade(metal, 1.3), sw * 0.3, False)
    bow = jitter(rng, pick(rng, PLASTIC), 10) if rng.random() < 0.35 else metal
    cv.circle(xb, 0, bow_r, shade(bow, 0.72))
    cv.circle(xb, 0, bow_r * 0.84, bow, mask=False)
    cv.ellipse(xb, 0, bow_r * 0.6, bow_r * 0.6, 0, shade(bow, 1.3), 1, False, arc=(200, 280))
    hole(cv, xb - bow_r * 0.4, 0, bow_r * 0.28)
    return cv.sprite()


def _battery(rng: np.random.Generator, s: int) -> Sprite:
    """An AA/AAA cell: a shiny cylinder with a coloured end band, a positive nub and a flat base."""
    length = s * rng.uniform(0.12, 0.17)
    w = length * rng.uniform(0.26, 0.33)
    cv = Canvas(side_for(length))
    body, band = (jitter(rng, c, 8) for c in pick(rng, BATTERY))
    x0, x1 = -length / 2, length / 2 - length * 0.06
    cylinder(cv, x0, x1, w, body)
    cylinder(cv, x1 - length * rng.uniform(0.2, 0.3), x1, w, band, mask=False)
    steel = jitter(rng, (196, 198, 205), 5)
    cylinder(cv, x1 - 0.5, length / 2, w * 0.36, steel)
    cv.ellipse(x0, 0, max(0.8, w * 0.1), w * 0.46, 0, shade(steel, 0.8))
    return cv.sprite()


def _pen(rng: np.random.Generator, s: int) -> Sprite:
    """A ballpoint pen: a long thin barrel, a cone tip, a cap with a pocket clip."""
    length = s * rng.uniform(0.2, 0.28)
    w = max(2.2, length * rng.uniform(0.065, 0.085))
    cv = Canvas(side_for(length))
    color = jitter(rng, pick(rng, PLASTIC + [(30, 40, 110), (120, 120, 126)]), 8)
    tip = length * 0.1
    x0, x1 = -length / 2, length / 2
    cv.poly(np.array([[x0, 0], [x0 + tip, -w * 0.38], [x0 + tip, w * 0.38]]), (170, 172, 180))
    cv.circle(x0 + 0.4, 0, max(0.6, w * 0.12), (40, 40, 44), mask=False)
    cylinder(cv, x0 + tip, x1, w, color)
    cap = length * rng.uniform(0.3, 0.4)
    cap_col = shade(color, 0.72) if rng.random() < 0.6 else jitter(rng, pick(rng, PLASTIC), 8)
    cylinder(cv, x1 - cap, x1, w * 1.1, cap_col)
    clip = (200, 202, 210) if rng.random() < 0.5 else shade(cap_col, 0.85)
    cv.line(x1 - cap * 0.85, -w * 0.1, x1 - w * 0.3, -w * 0.1, clip, max(1, w * 0.35), mask=False)
    return cv.sprite()


def _button(rng: np.random.Generator, s: int) -> Sprite:
    """A small sewing button: a dull plastic disc, a dished centre and 2 or 4 thread holes."""
    d = s * rng.uniform(0.045, 0.075)
    cv = Canvas(side_for(d))
    c = jitter(rng, pick(rng, BUTTON), 10)
    r = d / 2
    cv.circle(0, 0, r, shade(c, 0.72))
    cv.circle(0, 0, r * 0.84, c, mask=False)
    cv.circle(0, 0, r * 0.6, shade(c, 0.88), mask=False)
    holes = [(-1, 0), (1, 0)] if rng.random() < 0.5 else [(-1, -1), (1, -1), (-1, 1), (1, 1)]
    k = r * (0.28 if len(holes) == 2 else 0.22)
    for hx, hy in holes:
        cv.circle(hx * k, hy * k, max(0.55, r * 0.13), shade(c, 0.35), mask=False)
    cv.ellipse(0, 0, r * 0.9, r * 0.9, 0, shade(c, 1.25), 1, False, arc=(200, 260))
    return cv.sprite()


def _leaf(rng: np.random.Generator, s: int) -> Sprite:
    """A fallen leaf: a pointed blade, lighter midrib and veins, a short stem, slightly curved."""
    length = s * rng.uniform(0.12, 0.2)
    width = length * rng.uniform(0.32, 0.5)
    cv = Canvas(side_for(length * 1.1))
    c = jitter(rng, pick(rng, LEAF), 12)
    stem = length * 0.15
    xa, xt = -length / 2 + stem, length / 2
    t = np.linspace(0, np.pi, 14)
    xs = xa + (xt - xa) * (1 - np.cos(t)) / 2
    ys = width / 2 * np.sin(t) ** rng.uniform(0.7, 1.1) * (1 - 0.25 * (xs - xa) / (xt - xa))
    bend = rng.uniform(-0.35, 0.35) * length

    def curve(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        u = (x - xa) / (xt - xa)
        return np.stack([x, y + bend * u * u], axis=1)

    cv.poly(np.concatenate([curve(xs, ys), curve(xs[::-1], -ys[::-1])]), c)
    light, dark = shade(c, 1.25), shade(c, 0.8)
    mid = curve(np.linspace(xa, xt, 8), np.zeros(8))
    cv.polyline(mid, light, max(1, width * 0.07), mask=False)
    for u in np.linspace(0.2, 0.75, int(rng.integers(3, 5))):
        x = xa + u * (xt - xa)
        for sgn in (-1, 1):
            vx = np.array([x, x + width * 0.35])
            vy = np.array([0.0, sgn * width * 0.32 * (1 - u * 0.5)])
            cv.polyline(curve(vx, vy), light, 1, mask=False)
    if rng.random() < 0.5:  # age spots
        for _ in range(int(rng.integers(1, 4))):
            px, py = rng.uniform(xa, xt), rng.uniform(-0.25, 0.25) * width
            cv.circle(*curve(np.array([px]), np.array([py]))[0], width * 0.08, dark, mask=False)
    cv.polyline(curve(np.array([xa - stem, xa]), np.zeros(2)), shade(c, 0.6), max(1, width * 0.1))
    return cv.sprite()


def _bottle_cap(rng: np.random.Generator, s: int) -> Sprite:
    """A crimped metal crown cap: printed top face up, or the lined inside up."""
    d = s * rng.uniform(0.07, 0.095)
    cv = Canvas(side_for(d))
    c = jitter(rng, pick(rng, [*PLASTIC[:4], *GOLD[:1], *SILVER[:1], (30, 30, 34)]), 10)
    r, teeth = d / 2, 21
    a = np.linspace(0, 2 * np.pi, 2 * teeth, endpoint=False) + rng.uniform(0, np.pi)
    rad = np.where(np.arange(2 * teeth) % 2 == 0, r, r * 0.86)
    cv.poly(np.stack([rad * np.cos(a), rad * np.sin(a)], 1), shade(c, 0.66))
    if rng.random() < 0.8:  # printed top: solid colour, a logo blob off-centre, a glint
        cv.circle(0, 0, r * 0.8, c, mask=False)
        logo = jitter(rng, pick(rng, [(240, 240, 240), (230, 200, 40), (30, 30, 34)]), 8)
        ang = rng.uniform(0, 180)
        cv.ellipse(0, r * 0.1, r * 0.45, r * 0.22, ang, logo, mask=False)
        cv.ellipse(-r * 0.35, -r * 0.35, r * 0.22, r * 0.1, -45, shade(c, 1.5), mask=False)
    else:  # the inside up: a pale plastic liner filling most of the cap
        cv.circle(0, 0, r * 0.8, jitter(rng, (220, 220, 214), 6), mask=False)
        cv.ellipse(0, 0, r * 0.7, r * 0.7, 0, (150, 152, 158), 1, False, arc=(20, 110))
    return cv.sprite()


def _rubber_band(rng: np.random.Generator, s: int) -> Sprite:
    """A loose elastic loop: a thin wobbly closed curve with the floor showing inside."""
    size = s * rng.uniform(0.08, 0.13)
    cv = Canvas(side_for(size))
    c = jitter(rng, pick(rng, RUBBER), 10)
    t = np.linspace(0, 2 * np.pi, 41)
    rad = np.ones_like(t)
    for k in (2, 3):
        rad += rng.uniform(0.05, 0.2) * np.cos(k * t + rng.uniform(0, 2 * np.pi))
    sq = rng.uniform(0.45, 0.9)
    pts = np.stack([np.cos(t) * rad, np.sin(t) * rad * sq], 1)
    pts *= size / np.ptp(pts, axis=0).max()
    pts -= (pts.max(0) + pts.min(0)) / 2
    thick = max(1.3, s * rng.uniform(0.01, 0.014))
    cv.polyline(pts, c, thick)
    cv.polyline(pts * 0.985, shade(c, 1.2), max(1, thick * 0.35), mask=False)
    return cv.sprite()


def _toy_car(rng: np.random.Generator, s: int) -> Sprite:
    """A die-cast toy car from above: glossy body, dark windows, roof, wheels, head and tail lights."""
    length = s * rng.uniform(0.17, 0.25)
    w = length * rng.uniform(0.42, 0.5)
    cv = Canvas(side_for(length))
    paint = jitter(rng, pick(rng, [*PLASTIC, (190, 192, 200)]), 10)
    hl, hw = length / 2, w / 2
    tyre = (28, 28, 30)
    for x in (-hl * 0.6, hl * 0.6):
        for y in (-hw, hw):
            cv.poly(rect(x - length * 0.1, y - w * 0.12, x + length * 0.1, y + w * 0.12), tyre)
    ch = w * 0.22  # chamfered corners
    body = np.array(
        [[-hl + ch, -hw], [hl - ch, -hw], [hl, -hw + ch], [hl, hw - ch],
         [hl - ch, hw], [-hl + ch, hw], [-hl, hw - ch], [-hl, -hw + ch]]
    )  # fmt: skip
    cv.poly(body, shade(paint, 0.7))
    cv.poly(body * [0.93, 0.86], paint, mask=False)
    glass = (46, 56, 78)
    cv.poly(
        np.array([[hl * 0.42, -hw * 0.7], [hl * 0.12, -hw * 0.6], [hl * 0.12, hw * 0.6],
                  [hl * 0.42, hw * 0.7]]),
        glass,
        mask=False,
    )  # fmt: skip
    cv.poly(
        np.array([[-hl * 0.72, -hw * 0.62], [-hl * 0.5, -hw * 0.56], [-hl * 0.5, hw * 0.56],
                  [-hl * 0.72, hw * 0.62]]),
        glass,
        mask=False,
    )  # fmt: skip
    cv.poly(rect(-hl * 0.5, -hw * 0.56, hl * 0.12, hw * 0.56), shade(paint, 1.08), mask=False)
    cv.line(-hl * 0.4, -hw * 0.3, hl * 0.05, -hw * 0.3, shade(paint, 1.45), w * 0.08, False)
    for y in (-hw * 0.62, hw * 0.62):
        cv.circle(hl * 0.9, y, w * 0.09, (250, 240, 190), mask=False)
        cv.circle(-hl * 0.92, y, w * 0.08, (200, 30, 30), mask=False)
    return cv.sprite()


def _walk(rng: np.random.Generator, n: int, wiggle: float) -> np.ndarray:
    """A smooth random walk of n unit steps, centred on the origin."""
    turn = np.convolve(rng.normal(0, wiggle, n + 4), np.ones(5) / 5, mode="valid")
    heading = rng.uniform(0, 2 * np.pi) + np.cumsum(turn)
    pts = np.cumsum(np.stack([np.cos(heading), np.sin(heading)], 1), axis=0)
    return pts - (pts.max(0) + pts.min(0)) / 2


def _cable(rng: np.random.Generator, s: int) -> Sprite:
    """A loose length of insulated cable, curving over the floor, ending in a round plug."""
    span = s * rng.uniform(0.22, 0.34)
    cv = Canvas(side_for(span))
    c = jitter(rng, pick(rng, [(30, 30, 32), (228, 228, 226), (120, 120, 124), (40, 60, 140)]), 6)
    pts = _walk(rng, 24, 0.5)
    pts *= span / max(np.ptp(pts, axis=0).max(), 1e-6)
    thick = max(1.6, s * rng.uniform(0.013, 0.02))
    cv.polyline(pts, shade(c, 0.8), thick)
    cv.polyline(pts - [0, thick * 0.2], shade(c, 1.25), max(1, thick * 0.35), mask=False)
    d = pts[-1] - pts[-3]
    u = d / (np.linalg.norm(d) + 1e-9)
    plug = shade(c, 0.6) if sum(c) > 300 else shade(c, 1.6)
    a, b = pts[-1], pts[-1] + u * thick * 3.2
    cv.line(*a, *b, plug, thick * 1.9)
    cv.line(*b, *(b + u * thick * 1.6), (196, 198, 206), max(1, thick * 0.6))
    return cv.sprite()


def _hair_clip(rng: np.random.Generator, s: int) -> Sprite:
    """A snap hair clip: an elongated enamelled teardrop frame with a slot in the middle."""
    length = s * rng.uniform(0.1, 0.15)
    w = length * rng.uniform(0.36, 0.44)
    cv = Canvas(side_for(length))
    c = jitter(rng, pick(rng, [*PLASTIC, *GOLD[:1], *SILVER[:1], (240, 150, 180)]), 10)
    x0, x1 = -length / 2 + w / 2, length / 2 - w * 0.15
    outline = np.concatenate(
        [arc_points(x0, 0, w / 2, 90, 270), arc_points(x1, 0, w * 0.15, -90, 90)]
    )
    cv.poly(outline, shade(c, 0.75))
    cv.poly(outline * [0.97, 0.8], c, mask=False)
    cv.line(x0, -w * 0.28, x1, -w * 0.08, shade(c, 1.35), max(1, w * 0.12), mask=False)
    if rng.random() < 0.5:  # a printed motif: a dot or two of a second colour
        dot = jitter(rng, pick(rng, PLASTIC), 10)
        for k in range(int(rng.integers(1, 3))):
            cv.circle(x0 + w * 0.1 + k * w * 0.7, w * 0.12, w * 0.14, dot, mask=False)
    # The slot through the clip: small, near the wide end, so it still reads as a solid clip.
    slot = np.concatenate(
        [arc_points(x0, 0, w * 0.13, 90, 270), arc_points(x0 + length * 0.3, 0, w * 0.06, -90, 90)]
    )
    hole_poly(cv, slot)
    return cv.sprite()


_PIPS = {
    1: [(0, 0)],
    2: [(-1, -1), (1, 1)],
    3: [(-1, -1), (0, 0), (1, 1)],
    4: [(-1, -1), (1, -1), (-1, 1), (1, 1)],
    5: [(-1, -1), (1, -1), (0, 0), (-1, 1), (1, 1)],
    6: [(-1, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (1, 1)],
}


def _dice(rng: np.random.Generator, s: int) -> Sprite:
    """A die from above: a rounded square with a darker visible side face and its pips."""
    side = s * rng.uniform(0.055, 0.085)
    cv = Canvas(side_for(side * 1.3))
    body, pip = (jitter(rng, c, 8) for c in pick(rng, DICE))
    h, depth, ch = side / 2, side * 0.18, side * 0.16
    face = np.array(
        [[-h + ch, -h], [h - ch, -h], [h, -h + ch], [h, h - ch],
         [h - ch, h], [-h + ch, h], [-h, h - ch], [-h, -h + ch]]
    )  # fmt: skip
    cv.poly(face + [depth, depth], shade(body, 0.6))
    cv.poly(face, body)
    for px, py in _PIPS[int(rng.integers(1, 7))]:
        cv.circle(px * side * 0.27, py * side * 0.27, max(0.6, side * 0.085), pip, mask=False)
    return cv.sprite()


PRETRAIN_DRAWERS: Registry[Drawer] = Registry.of_functions(
    "pretraining drawer", PRETRAIN_CATEGORIES, globals()
)
