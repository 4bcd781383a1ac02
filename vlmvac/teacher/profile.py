"""The simulated teacher's error model: a `TeacherProfile` of rates (knobs), the item and floor
attributes they depend on, and the per-(seed, frame, knob) random streams that draw them.

Every knob is a field with its default and the source of that default in its metadata
(`docs/teacher.md` explains each). `oracle` sets every rate to 0: the simulated teacher answers
as it did before the error model existed. `scaled(k)` multiplies every rate by k (clipped to 1).
This is the only module of the teacher that imports the synthetic world's catalogue.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np

from vlmvac.sources.world import WORLDS
from vlmvac.sources.world.large.floors import FLOOR_KIND, FLOOR_PATTERNED
from vlmvac.sources.world.large.items import (
    LARGE_FINISH,
    LARGE_SIZE,
    TRANSLUCENT,
)

PROFILES = ("default", "paper", "oracle")

# Thin: a stroke a few pixels wide, whose box is mostly floor (the catalogue has no such class).
THIN = frozenset({"nails", "paperclip", "hair", "safety pin"})
# Look-alikes among the world's own categories (both directions); a VLM that errs names one of
# these. Pairs whose other half is not in a world are skipped there.
LOOK_ALIKES: dict[str, tuple[str, ...]] = {
    "nails": ("paperclip", "safety pin", "thumbtack"),
    "paperclip": ("nails", "safety pin"),
    "safety pin": ("paperclip", "nails"),
    "thumbtack": ("nails", "earring"),
    "ring": ("earring", "paperclip"),
    "earring": ("ring", "thumbtack"),
    "glass bead": ("pill", "toy ball"),
    "pill": ("glass bead", "cereal"),
    "socks": ("towel",),
    "towel": ("socks",),
    "crumbs": ("sprinkles", "cereal", "rice"),
    "sprinkles": ("crumbs", "glitter"),
    "glitter": ("sprinkles", "sand"),
    "rice": ("crumbs", "cereal"),
    "cereal": ("crumbs", "rice"),
    "sand": ("dust", "coffee grounds"),
    "coffee grounds": ("sand", "dust"),
    "dust": ("hair", "sand"),
    "hair": ("dust",),
    "lego": ("puzzle piece", "USB drive"),
    "puzzle piece": ("lego",),
    "USB drive": ("lego", "earbud"),
    "earbud": ("USB drive", "pill"),
    "pet feces": ("pet vomit",),
    "pet vomit": ("pet feces", "liquid spill"),
    "liquid spill": ("pet vomit",),
    "glass shards": ("liquid spill",),
    "shoe": ("socks",),
    "phone": ("book",),
    "book": ("phone",),
    "toy ball": ("glass bead",),
}
# Items whose action a VLM may reasonably get wrong: small hard things it may judge safe to
# vacuum, and debris it may judge worth avoiding.
AMBIGUOUS = frozenset(
    {
        "paperclip",
        "puzzle piece",
        "thumbtack",
        "safety pin",
        "glass bead",
        "earring",
        "hair",
        "glitter",
        "sand",
        "cereal",
    }
)
# Hallucinated items: what a VLM "sees" in a busy pattern (small avoid items).
HALLUCINATED = ("nails", "paperclip", "ring", "lego", "puzzle piece", "earring", "pill")


def _knob(default: float, source: str, rate: bool = True) -> Any:
    return field(default=default, metadata={"source": source, "rate": rate})


@dataclass(frozen=True)
class TeacherProfile:
    """The error model's knobs: probabilities (rates) and the loose-box IoU distribution."""

    name: str = "default"
    # grounding (per true avoid box, unless said otherwise)
    miss_base: float = _knob(
        0.05, "chosen: no published recall for an easy object on a plain floor fits; a floor"
    )
    miss_small: float = _knob(
        0.20, "OWL-ViT/OWLv2 report no APs; COCO-style detectors lose most on small objects"
    )
    miss_thin: float = _knob(0.15, "chosen conservatively: thin strokes give weak box evidence")
    miss_low_contrast: float = _knob(
        0.15, "chosen conservatively: COCO-O/COCO-C show open-vocabulary detectors degrade"
    )
    miss_translucent: float = _knob(0.25, "chosen conservatively: the floor shows through")
    miss_busy_floor: float = _knob(
        0.10, "chosen conservatively: a patterned floor is clutter for the detector"
    )
    miss_second: float = _knob(0.15, "chosen: each item after the first, as a grounder's top-1")
    miss_description: float = _knob(
        0.30, "D3 (described objects): OWL-ViT-base mAP 8.6, far below its category-name AP"
    )
    box_loose: float = _knob(0.30, "chosen: the AP50 vs AP(.5:.95) gap of open-vocab detectors")
    loose_iou_mean: float = _knob(0.62, "chosen: loose boxes straddle the 0.5 match", rate=False)
    loose_iou_sd: float = _knob(0.12, "chosen", rate=False)
    extra_box: float = _knob(
        0.10, "chosen: per avoid frame, a false positive on something in the image"
    )
    extra_score_low: float = _knob(
        0.10, "OWL-ViT: false positives on parts and textures score above the 0.1 line", rate=False
    )
    extra_score_high: float = _knob(
        0.50, "chosen: below most true objects' scores (0.3-0.9), above some", rate=False
    )
    absent_box: float = _knob(
        0.30, "chosen: OWL-ViT queried for an absent item boxes a texture above 0.1"
    )
    # naming (per answer)
    confusion: float = _knob(
        0.10, "chosen: H-POPE finds fine-grained attributes hallucinated more than objects"
    )
    wrong_action: float = _knob(0.15, "chosen: no benchmark measures avoid/suck judgement")
    description: float = _knob(0.15, "chosen: free-form wording instead of a name")
    floor_drift: float = _knob(0.10, "chosen: another name for the same floor")
    floor_drift_pattern: float = _knob(0.15, "chosen: patterned floors are described loosely")
    floor_drift_lighting: float = _knob(0.10, "chosen: dim or bright frames change colour words")
    hallucination: float = _knob(
        0.05, "POPE/CHAIR: LVLMs name absent objects (CHAIR_S 13-33% in captions)"
    )
    hallucination_busy: float = _knob(0.10, "POPE: co-occurrence and clutter raise it")
    miscount: float = _knob(
        0.08, "Testolin et al. 2024: counts in the subitizing range are mostly, not always, right"
    )
    format_drift: float = _knob(0.02, "chosen: no published format-adherence rate fits")
    # systematic errors (not a rate: never scaled)
    consistency: float = _knob(
        0.5,
        "chosen (no published share): at temperature 0 a VLM's answer is a function of the "
        "image, and POPE finds hallucinations driven by object co-occurrence, not chance",
        rate=False,
    )

    def scaled(self, scale: float) -> TeacherProfile:
        """Every rate times `scale`, clipped to [0, 1]; the loose-box IoU shape is kept."""
        if not np.isfinite(scale) or scale < 0:
            raise ValueError(f"teacher error scale must be >= 0, got {scale}")
        changes = {
            f.name: float(min(1.0, getattr(self, f.name) * scale))
            for f in fields(self)
            if f.metadata.get("rate")
        }
        return replace(self, **changes)

    @property
    def is_oracle(self) -> bool:
        """True when every rate is 0: the answers are the oracle's."""
        return all(getattr(self, f.name) == 0 for f in fields(self) if f.metadata.get("rate"))

    def digest(self) -> str:
        """A short digest of every knob's value (the reply cache keys on it)."""
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:10]


# The knobs of what the VLM says (the rest are the grounder's); `paper` scales these only.
NAMING = (
    "confusion",
    "wrong_action",
    "description",
    "floor_drift",
    "floor_drift_pattern",
    "floor_drift_lighting",
    "hallucination",
    "hallucination_busy",
    "miscount",
    "format_drift",
)
# `paper`: the naming knobs times this, fitted so that cluster-eval's language purity on seeds
# 0-2 is the paper's 93.11% with GPT-4o's answers (docs/teacher.md); grounding as `default`.
PAPER_NAMING_SCALE = 0.15


def rates() -> tuple[str, ...]:
    """The names of the profile's rate knobs."""
    return tuple(f.name for f in fields(TeacherProfile) if f.metadata.get("rate"))


def make_profile(name: str = "default", scale: float = 1.0) -> TeacherProfile:
    """The named profile (`default`, `paper` or `oracle`) with every rate times `scale`."""
    if name not in PROFILES:
        raise ValueError(f"unknown teacher profile {name!r}; choose from {', '.join(PROFILES)}")
    base = TeacherProfile()
    if name == "oracle":
        base = replace(base.scaled(0.0), name="oracle")
    elif name == "paper":
        naming = {k: min(1.0, getattr(base, k) * PAPER_NAMING_SCALE) for k in NAMING}
        base = replace(base, name="paper", **naming)
    return base.scaled(scale) if scale != 1.0 else base


def stream(seed: int, frame_id: str, knob: str, *extra: str) -> np.random.Generator:
    """The random stream of one knob on one frame: a stable hash of (seed, frame, knob)."""
    key = "\x1f".join(["teacher-profile", str(seed), frame_id, knob, *extra]).encode()
    return np.random.default_rng(int.from_bytes(hashlib.sha256(key).digest()[:8], "little"))


def tied(
    seed: int, frame_id: str, knob: str, group: str, consistency: float, *extra: str
) -> np.random.Generator:
    """The knob's stream on one frame: with probability `consistency` the stream of the frame's
    `group` (its true item and floor), which every frame of the group shares across days, so the
    same item on the same floor draws the same error; otherwise the frame's own stream."""
    if consistency > 0 and stream(seed, frame_id, knob, "tied", *extra).random() < consistency:
        return stream(seed, f"group\x1e{group}", knob, *extra)
    return stream(seed, frame_id, knob, *extra)


# ---- what the error model knows about an item or a floor


def size_of(item: str) -> str | None:
    """The catalogue's size class of a category (small/large; None: NONE or unknown)."""
    return LARGE_SIZE.get(item)


def finish_of(item: str) -> str:
    """The catalogue's finish of a category (shiny/dull)."""
    return LARGE_FINISH.get(item, "dull")


def is_translucent(item: str) -> bool:
    """Whether the floor shows through the item."""
    return item in TRANSLUCENT


def is_thin(item: str) -> bool:
    """Whether the item is a thin stroke."""
    return item in THIN


def floor_kind(floor: str) -> str:
    """carpet, wood, tile or rug."""
    return FLOOR_KIND.get(floor, "floor")


def is_busy(floor: str) -> bool:
    """Whether the floor is patterned (clutter for the teacher)."""
    return floor in FLOOR_PATTERNED


def look_alikes(item: str, world: str) -> tuple[str, ...]:
    """The item's look-alikes that exist in `world`."""
    have = set(WORLDS[world].categories)
    return tuple(c for c in LOOK_ALIKES.get(item, ()) if c in have)


def action_in(item: str, world: str) -> str | None:
    """The world's action for a category (None: not one of the world's)."""
    return WORLDS[world].action.get(item)


# ---- what the teacher sees in the pixels

_COLOURS = {
    "black": (30, 30, 30),
    "white": (235, 235, 235),
    "gray": (128, 128, 128),
    "silver": (190, 192, 200),
    "red": (200, 45, 45),
    "orange": (225, 130, 40),
    "yellow": (230, 205, 50),
    "gold": (215, 175, 75),
    "green": (55, 160, 75),
    "blue": (55, 95, 205),
    "purple": (140, 75, 180),
    "pink": (235, 150, 180),
    "brown": (110, 70, 40),
    "beige": (205, 185, 150),
}
_NAMES = tuple(_COLOURS)
_RGB = np.array([_COLOURS[n] for n in _NAMES], np.float32)
# An item whose brightest-differing pixels are closer than this (RGB distance / 255) to the
# floor around it is low-contrast: our choice (about 40 levels on one channel).
LOW_CONTRAST = 0.16


def _ring(image: np.ndarray, box: np.ndarray, pad: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """(pixels inside the box, pixels in a `pad`-wide ring around it), float32 RGB."""
    h, w = image.shape[:2]
    x0, y0, x1, y1 = (int(round(v)) for v in box)
    x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
    inside = image[y0:y1, x0:x1].reshape(-1, 3).astype(np.float32)
    X0, Y0, X1, Y1 = max(0, x0 - pad), max(0, y0 - pad), min(w, x1 + pad), min(h, y1 + pad)
    around = image[Y0:Y1, X0:X1].astype(np.float32)
    mask = np.ones(around.shape[:2], bool)
    mask[y0 - Y0 : y1 - Y0, x0 - X0 : x1 - X0] = False
    return inside, around[mask].reshape(-1, 3)


def contrast(image: np.ndarray, box: np.ndarray) -> float:
    """How far the box's most-differing pixels (90th percentile) are from the floor around it."""
    inside, around = _ring(image, box)
    if not len(inside) or not len(around):
        return 1.0
    d = np.linalg.norm(inside - np.median(around, axis=0), axis=1) / 255.0
    return float(np.percentile(d, 90))


def colour_word(image: np.ndarray, box: np.ndarray) -> str:
    """The colour name closest to the pixels in the box that differ most from the floor."""
    inside, around = _ring(image, box)
    if not len(inside) or not len(around):
        return "gray"
    d = np.linalg.norm(inside - np.median(around, axis=0), axis=1)
    item = inside[d >= np.percentile(d, 75)]
    mean = item.mean(axis=0)
    return _NAMES[int(np.argmin(np.linalg.norm(_RGB - mean, axis=1)))]


def lighting(image: np.ndarray) -> str:
    """dim, bright or even: what the frame's mean luminance suggests to a VLM."""
    lum = float(np.asarray(image, np.float32).mean())
    return "dim" if lum < 85 else "bright" if lum > 175 else "even"


def position_word(image: np.ndarray, box: np.ndarray) -> str:
    """Where the box sits in the view, in a VLM's words."""
    h, w = image.shape[:2]
    cx, cy = (box[0] + box[2]) / 2 / w, (box[1] + box[3]) / 2 / h
    if 0.3 < cx < 0.7 and 0.3 < cy < 0.7:
        return "in the middle"
    if cy >= 0.7:
        return "near the bottom edge"
    if cy <= 0.3:
        return "near the top"
    return "on the left" if cx < 0.5 else "on the right"
