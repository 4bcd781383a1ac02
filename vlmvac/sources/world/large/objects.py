"""The large world's new objects to avoid: small ones (jewellery, office bits) and large ones
(shoes, phones, spills), each a sprite placed in the frame."""

from __future__ import annotations

import numpy as np

from vlmvac.sources.world.sprites import (
    GOLD,
    SILVER,
    Canvas,
    Sprite,
    faded,
    jitter,
    pick,
    rect,
    shade,
    side_for,
)

# ---- avoid, small ----


def _earring(rng: np.random.Generator, s: int) -> Sprite:
    """A metal hoop or a stud with a stone, and its hook."""
    d = s * rng.uniform(0.05, 0.08)
    cv = Canvas(side_for(d * 1.6))
    metal = jitter(rng, pick(rng, GOLD + SILVER), 8)
    if rng.random() < 0.5:
        cv.ellipse(0, 0, d / 2, d / 2, 0, metal, max(1.2, d * 0.12))
    else:
        cv.circle(0, 0, d * 0.3, shade(metal, 0.7))
        cv.circle(0, 0, d * 0.22, pick(rng, [(235, 240, 255), (200, 40, 60), (60, 90, 220)]))
    cv.line(0, -d / 2, d * 0.3, -d * 0.8, metal, max(1, d * 0.1))
    cv.circle(-d * 0.1, -d * 0.1, max(0.6, d * 0.08), (255, 255, 255), mask=False)
    return cv.sprite()


def _thumbtack(rng: np.random.Generator, s: int) -> Sprite:
    """A coloured plastic head with a steel pin seen at a slant."""
    d = s * rng.uniform(0.05, 0.075)
    cv = Canvas(side_for(d * 2))
    head = jitter(rng, pick(rng, [(210, 40, 40), (40, 90, 200), (240, 200, 30), (40, 160, 70)]))
    cv.line(0, 0, d * 1.1, d * 0.2, (190, 192, 200), max(1, d * 0.12))
    cv.circle(0, 0, d / 2, shade(head, 0.75))
    cv.circle(-d * 0.05, -d * 0.05, d * 0.38, head, mask=False)
    cv.circle(-d * 0.15, -d * 0.15, d * 0.1, (255, 255, 255), mask=False)
    return cv.sprite()


def _pill(rng: np.random.Generator, s: int) -> Sprite:
    """A tablet or a two-tone capsule."""
    length = s * rng.uniform(0.05, 0.09)
    cv = Canvas(side_for(length))
    if rng.random() < 0.5:
        cv.ellipse(0, 0, length / 2, length * 0.4, 0, jitter(rng, (236, 234, 228), 6))
        cv.line(0, -length * 0.3, 0, length * 0.3, (200, 198, 192), 1, mask=False)
    else:
        a = jitter(rng, pick(rng, [(200, 40, 40), (40, 90, 200), (240, 200, 30), (230, 230, 230)]))
        b = jitter(rng, (236, 234, 228), 6)
        w = length * 0.36
        cv.line(-length / 2 + w / 2, 0, 0, 0, a, w)
        cv.line(0, 0, length / 2 - w / 2, 0, b, w)
    return cv.sprite(soft=0.2)


def _safety_pin(rng: np.random.Generator, s: int) -> Sprite:
    """A steel safety pin: two legs, a coil at one end, a clasp at the other."""
    length = s * rng.uniform(0.1, 0.16)
    cv = Canvas(side_for(length))
    steel = jitter(rng, pick(rng, SILVER), 6)
    w, t = length * 0.16, max(1.0, s * 0.01)
    cv.line(-length / 2, 0, length / 2, -w / 2, steel, t)
    cv.line(-length / 2, 0, length / 2, w / 2, steel, t)
    cv.ellipse(-length / 2, 0, w * 0.45, w * 0.45, 0, steel, t)
    cv.poly(rect(length / 2 - w, -w * 0.7, length / 2 + w * 0.3, w * 0.7), shade(steel, 0.85))
    return cv.sprite()


def _glass_bead(rng: np.random.Generator, s: int) -> Sprite:
    """A coloured glass bead: a see-through sphere with a hole and a bright highlight."""
    d = s * rng.uniform(0.04, 0.065)
    cv = Canvas(side_for(d))
    col = jitter(rng, pick(rng, [(60, 120, 220), (40, 180, 120), (220, 60, 80), (240, 200, 60)]))
    cv.circle(0, 0, d / 2, col)
    cv.circle(0, 0, d * 0.12, shade(col, 0.4), mask=False)
    cv.circle(-d * 0.18, -d * 0.18, d * 0.1, (255, 255, 255), mask=False)
    return faded(cv.sprite(), 0.7)


def _earbud(rng: np.random.Generator, s: int) -> Sprite:
    """A glossy wireless earbud: a round body and a short stem."""
    length = s * rng.uniform(0.08, 0.12)
    cv = Canvas(side_for(length))
    body = pick(rng, [(240, 240, 242), (30, 30, 34)])
    cv.line(0, 0, length * 0.6, 0, shade(body, 0.9), length * 0.2)
    cv.circle(0, 0, length * 0.26, body)
    cv.circle(-length * 0.08, -length * 0.08, length * 0.06, (255, 255, 255), mask=False)
    return cv.sprite(soft=0.2)


# ---- avoid, large ----


def _shoe(rng: np.random.Generator, s: int) -> Sprite:
    """A shoe from above: a sole outline, an upper, an opening and laces."""
    length = s * rng.uniform(0.3, 0.42)
    cv = Canvas(side_for(length))
    upper = jitter(
        rng,
        pick(rng, [(40, 40, 44), (230, 230, 232), (150, 40, 40), (60, 80, 140), (120, 84, 56)]),
    )
    cv.ellipse(0, 0, length / 2, length * 0.2, 0, shade(upper, 0.6))
    cv.ellipse(length * 0.02, 0, length * 0.46, length * 0.17, 0, upper, mask=False)
    cv.ellipse(-length * 0.22, 0, length * 0.12, length * 0.09, 0, shade(upper, 0.35), mask=False)
    for k in range(4):
        x = -length * 0.05 + k * length * 0.07
        cv.line(x, -length * 0.07, x, length * 0.07, (235, 235, 230), max(1, s * 0.008), mask=False)
    return cv.sprite(soft=0.25)


def _phone(rng: np.random.Generator, s: int) -> Sprite:
    """A smartphone face up: a dark glossy screen in a thin frame, with a glare streak."""
    length = s * rng.uniform(0.24, 0.32)
    w = length * 0.48
    cv = Canvas(side_for(length))
    frame = jitter(rng, pick(rng, [(30, 30, 34)] + SILVER + GOLD), 6)
    cv.poly(rect(-length / 2, -w / 2, length / 2, w / 2), frame)
    screen = (18, 20, 28) if rng.random() < 0.7 else tuple(rng.uniform(40, 200, 3))
    m = w * 0.07
    cv.poly(rect(-length / 2 + m, -w / 2 + m, length / 2 - m, w / 2 - m), screen, mask=False)
    glare = np.array(
        [
            [-length * 0.3, -w / 2 + m],
            [-length * 0.1, -w / 2 + m],
            [-length * 0.25, w / 2 - m],
            [-length * 0.45, w / 2 - m],
        ]
    )
    cv.poly(glare, (90, 96, 110), mask=False)
    return cv.sprite()


def _book(rng: np.random.Generator, s: int) -> Sprite:
    """A closed book: a coloured cover, a darker spine and a title band."""
    length = s * rng.uniform(0.28, 0.38)
    w = length * rng.uniform(0.65, 0.78)
    cv = Canvas(side_for(length))
    cover = jitter(rng, tuple(rng.uniform(40, 220, 3)), 0)
    cv.poly(rect(-length / 2, -w / 2, length / 2, w / 2), cover)
    cv.poly(rect(-length / 2, -w / 2, -length * 0.4, w / 2), shade(cover, 0.6), mask=False)
    band = jitter(rng, pick(rng, [(240, 236, 220), (20, 20, 24), (212, 170, 60)]), 8)
    cv.poly(rect(-length * 0.25, -w * 0.2, length * 0.35, -w * 0.05), band, mask=False)
    return cv.sprite()


def _blob(cv: Canvas, rng: np.random.Generator, r: float, color, k: int = 12) -> None:
    """An irregular rounded blob of mean radius r at the canvas centre."""
    ang = np.linspace(0, 2 * np.pi, k, endpoint=False)
    rad = r * (1 + 0.35 * np.convolve(rng.normal(0, 1, k + 2), [0.3, 0.4, 0.3], "valid"))
    pts = np.stack([rad * np.cos(ang), rad * np.sin(ang) * rng.uniform(0.6, 1.0)], 1)
    cv.poly(pts, color)


def _liquid_spill(rng: np.random.Generator, s: int) -> Sprite:
    """A clear or tinted puddle: mostly see-through, with a bright rim of reflections."""
    r = s * rng.uniform(0.13, 0.2)
    cv = Canvas(side_for(2.6 * r))
    tint = pick(rng, [(200, 210, 230), (150, 90, 50), (230, 220, 150), (180, 40, 60)])
    _blob(cv, rng, r, tint, 16)
    for _ in range(3):
        a = rng.uniform(0, 2 * np.pi)
        cv.ellipse(
            np.cos(a) * r * 0.5,
            np.sin(a) * r * 0.4,
            r * 0.2,
            r * 0.05,
            np.degrees(a),
            (250, 250, 255),
            mask=False,
        )
    return faded(cv.sprite(), 0.5)


def _pet_vomit(rng: np.random.Generator, s: int) -> Sprite:
    """A lumpy yellow-brown puddle with chunks, a little see-through at the edges."""
    r = s * rng.uniform(0.1, 0.15)
    cv = Canvas(side_for(2.6 * r))
    base = jitter(rng, pick(rng, [(178, 150, 70), (150, 120, 60), (196, 170, 100)]), 10)
    _blob(cv, rng, r, base, 14)
    for _ in range(int(rng.integers(5, 11))):
        x, y = rng.normal(0, r * 0.4, 2)
        cv.ellipse(
            x,
            y,
            r * rng.uniform(0.08, 0.18),
            r * rng.uniform(0.06, 0.12),
            rng.uniform(0, 180),
            shade(base, rng.uniform(0.6, 1.2)),
            mask=False,
        )
    return faded(cv.sprite(soft=0.2), 0.85)


def _glass_shards(rng: np.random.Generator, s: int) -> Sprite:
    """Broken glass: a few angular see-through pieces with bright edges."""
    extent = s * rng.uniform(0.22, 0.3)
    cv = Canvas(side_for(extent))
    for _ in range(int(rng.integers(3, 6))):
        c = rng.uniform(-extent * 0.3, extent * 0.3, 2)
        pts = c + rng.uniform(-extent * 0.2, extent * 0.2, (3, 2))
        cv.poly(pts, (205, 220, 225))
        cv.polyline(np.vstack([pts, pts[:1]]), (255, 255, 255), 1, mask=False)
    return faded(cv.sprite(), 0.55)


def _towel(rng: np.random.Generator, s: int) -> Sprite:
    """A crumpled towel: a soft rectangle with fold shadows and a stripe."""
    length = s * rng.uniform(0.34, 0.45)
    w = length * rng.uniform(0.5, 0.7)
    cv = Canvas(side_for(length))
    color = jitter(
        rng,
        pick(
            rng, [(240, 240, 236), (60, 110, 190), (220, 110, 120), (120, 170, 120), (232, 200, 90)]
        ),
    )
    cv.poly(rect(-length / 2, -w / 2, length / 2, w / 2) + rng.normal(0, s * 0.01, (4, 2)), color)
    for _ in range(3):
        x = rng.uniform(-length * 0.4, length * 0.4)
        cv.line(
            x,
            -w / 2,
            x + rng.uniform(-5, 5),
            w / 2,
            shade(color, 0.8),
            max(1, s * 0.012),
            mask=False,
        )
    y = rng.uniform(-w * 0.35, w * 0.35)
    cv.line(-length / 2, y, length / 2, y, shade(color, 0.6), max(1, s * 0.015), mask=False)
    return cv.sprite(soft=0.4)


def _toy_ball(rng: np.random.Generator, s: int) -> Sprite:
    """A glossy rubber ball: shaded sphere, a stripe and a specular highlight."""
    d = s * rng.uniform(0.18, 0.26)
    cv = Canvas(side_for(d))
    color = jitter(rng, pick(rng, [(220, 40, 40), (40, 90, 210), (240, 200, 30), (40, 170, 80)]))
    cv.circle(0, 0, d / 2, shade(color, 0.6))
    cv.circle(-d * 0.06, -d * 0.06, d * 0.42, color, mask=False)
    cv.ellipse(0, 0, d * 0.45, d * 0.12, rng.uniform(0, 180), (240, 240, 240), mask=False)
    cv.circle(-d * 0.18, -d * 0.18, d * 0.08, (255, 255, 255), mask=False)
    return cv.sprite()
