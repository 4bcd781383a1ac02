"""The box parser for grounding answers in a VLM's own conventions.

The boxes are found leniently (JSON in a fence or not, any key, corner or size keys,
`(x1,y1),(x2,y2)` pairs, `<loc_N>` tokens), but what their numbers mean is declared
(`BOX_FORMATS`, `--grounder-box-format`), not guessed: under `auto` an answer whose numbers read
as different boxes in pixels and in 0-1000 gets no box.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from vlmvac.teacher.base import AmbiguousBoxFormat, TeacherReply
from vlmvac.teacher.parse import without_reasoning
from vlmvac.types import empty_boxes


@dataclass(frozen=True)
class BoxFormat:
    """How a model writes a box's corners: the space its numbers are in, and their order."""

    space: str  # auto, pixels (of the frame sent), 0-1000, 0-1, resized or bins (<loc_N>)
    says: str  # one line for the docs
    yx: bool = False  # [ymin, xmin, ymax, xmax]


# The choices of RunConfig.grounder_box_format, in its order.
BOX_FORMATS: dict[str, BoxFormat] = {
    "auto": BoxFormat(
        "auto",
        "only what the answer settles itself: Gemini's `box_2d`, Florence-2's `<loc_N>`, numbers "
        "that fit one space alone; an answer that reads as different boxes in 0-1, pixels or "
        "0-1000 (or, under `bbox`, as corners or as `[x, y, w, h]`) gets no box and one warning",
    ),
    "pixels": BoxFormat("pixels", "`[x1, y1, x2, y2]` in pixels of the frame as sent"),
    "0-1000": BoxFormat("0-1000", "`[x1, y1, x2, y2]` normalised to 0-1000 of each side"),
    "0-1": BoxFormat("0-1", "`[x1, y1, x2, y2]` normalised to 0-1 of each side"),
    "resized": BoxFormat(
        "resized",
        "`[x1, y1, x2, y2]` in pixels of the model's resized input (Qwen's `smart_resize`: "
        "each side rounded to a multiple of 28, the area kept within 3136-12845056 pixels)",
    ),
    "qwen2-vl": BoxFormat(
        "0-1000", "`<|box_start|>(x1,y1),(x2,y2)<|box_end|>`, corners on 0-1000 (x first)"
    ),
    "qwen2.5-vl": BoxFormat(
        "resized",
        'JSON `[{"bbox_2d": [x1, y1, x2, y2], "label": ...}]`, corners in pixels of its '
        "resized input (as `resized`)",
    ),
    "gemini": BoxFormat(
        "0-1000", "JSON `box_2d`: `[ymin, xmin, ymax, xmax]` on 0-1000 (y first)", yx=True
    ),
    "florence-2": BoxFormat(
        "bins",
        "`<loc_x1><loc_y1><loc_x2><loc_y2>`: corners as bins 0-999 of 1/1000 of each side, "
        "read at the bin's centre",
    ),
    "gpt-4o": BoxFormat(
        "pixels", "`[x1, y1, x2, y2]` corners in pixels of the image sent, as the prompt asks"
    ),
}

# Under auto, a model whose name names its family writes that family's boxes: a declaration (by
# the name the user gave), not a guess from the numbers. Matched on the lowercased name without
# separators, first match wins (Qwen2.5-VL before Qwen2-VL). Qwen3-VL and others are not here:
# their answers are read as auto reads any answer.
FAMILY_NAMES: tuple[tuple[str, str], ...] = (
    ("qwen2.5vl", "qwen2.5-vl"),
    ("qwen25vl", "qwen2.5-vl"),
    ("qwen2vl", "qwen2-vl"),
    ("gemini", "gemini"),
    ("florence2", "florence-2"),
    ("gpt4o", "gpt-4o"),
    ("gpt4.1", "gpt-4o"),
)


def family_format(model: str) -> str | None:
    """The BOX_FORMATS preset a model's name declares (e.g. `Qwen/Qwen2.5-VL-7B-Instruct`,
    `qwen2.5vl:7b`, `gpt-4o-mini`), or None."""
    key = re.sub(r"[^a-z0-9.]", "", str(model).lower())
    return next((fmt for name, fmt in FAMILY_NAMES if name in key), None)


# Qwen2.5-VL-*-Instruct's preprocessor_config.json (vLLM and transformers read it): patches of
# 14 merged 2 x 2, and the area bounds of its smart_resize.
QWEN_FACTOR = 28
QWEN_MIN_PIXELS = 56 * 56
QWEN_MAX_PIXELS = 16384 * 28 * 28
# Under auto a reading whose boxes pass a side by more than this share cannot be the answer's: a
# box may overshoot a little, so a wide margin leaves more answers ambiguous, never misread.
MARGIN = 0.25

MAX_ANSWER_CHARS = 8000  # far more than any box list; longer text is not an answer
_CORNERS = (("x1", "y1", "x2", "y2"), ("xmin", "ymin", "xmax", "ymax"))
_CORNERS += (("left", "top", "right", "bottom"), ("x_min", "y_min", "x_max", "y_max"))
_SIZES = (("x", "y", "width", "height"), ("x", "y", "w", "h"))
_XYXY_KEYS = ("bbox_2d", "bbox", "box", "bounding_box", "coordinates", "coords")
_YXYX_KEYS = ("box_2d",)  # Gemini
_NAMED = "named"  # a box given by coordinate names (x1/y1/x2/y2, x/y/width/height): no order
_NUM = r"-?\d+(?:\.\d+)?"
_PAIR_BOX = re.compile(
    rf"\(\s*({_NUM})\s*,\s*({_NUM})\s*\)\s*,?\s*\(\s*({_NUM})\s*,\s*({_NUM})\s*\)"
)
_LOC_BOX = re.compile(r"<loc_(\d+)>\s*<loc_(\d+)>\s*<loc_(\d+)>\s*<loc_(\d+)>")
_FENCE = re.compile(r"```(?:json|JSON)?\s*(.*?)```", re.DOTALL)


class BoxParseError(ValueError):
    """A grounding answer whose box holds a number no coordinate can be (NaN, infinite, past
    float range): the reply is broken, not an answer that there is no box."""


def smart_resize(height: int, width: int) -> tuple[int, int]:
    """The (height, width) Qwen2-VL's and Qwen2.5-VL's processors resize an image to: sides
    rounded to multiples of 28, the area scaled into [QWEN_MIN_PIXELS, QWEN_MAX_PIXELS]."""
    f = QWEN_FACTOR
    h, w = max(f, round(height / f) * f), max(f, round(width / f) * f)
    if h * w > QWEN_MAX_PIXELS:
        shrink = math.sqrt(height * width / QWEN_MAX_PIXELS)
        h = max(f, math.floor(height / shrink / f) * f)
        w = max(f, math.floor(width / shrink / f) * f)
    elif h * w < QWEN_MIN_PIXELS:
        grow = math.sqrt(QWEN_MIN_PIXELS / (height * width))
        h, w = math.ceil(height * grow / f) * f, math.ceil(width * grow / f) * f
    return h, w


def _number(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        return float(v)
    except OverflowError:  # an integer past float range, e.g. 400 digits
        return math.inf if v > 0 else -math.inf


def _four(v: Any) -> list[float] | None:
    """A list of exactly four numbers, else None."""
    if not isinstance(v, list) or len(v) != 4:
        return None
    nums = [_number(x) for x in v]
    return None if any(x is None for x in nums) else nums  # type: ignore[return-value]


def _from_keys(d: dict) -> list[float] | None:
    """Corner keys (x1/y1/x2/y2 and kin) or top-left + size keys, as xyxy."""
    low = {str(k).lower(): v for k, v in d.items()}
    for names in _CORNERS:
        vals = _four([low.get(k) for k in names])
        if vals is not None:
            return vals
    for names in _SIZES:
        vals = _four([low.get(k) for k in names])
        if vals is not None:
            x, y, w, h = vals
            return [x, y, x + w, y + h]
    return None


def _collect(value: Any, out: list[tuple[list[float], str]], key: str = "", depth: int = 0):
    """Every box in a JSON value as (numbers, the key they came under), in the order they appear."""
    if depth > 8:
        return
    four = _four(value)
    if four is not None:
        out.append((four, key))
        return
    if isinstance(value, list):
        for v in value:
            _collect(v, out, key, depth + 1)
        return
    if not isinstance(value, dict):
        return
    low = {str(k).lower(): v for k, v in value.items()}
    for k in _YXYX_KEYS + _XYXY_KEYS:
        if k in low:
            _collect(low[k], out, k, depth + 1)
            return
    keyed = _from_keys(value)
    if keyed is not None:
        out.append((keyed, _NAMED))
        return
    for v in value.values():
        _collect(v, out, key, depth + 1)


def _json_values(text: str) -> Iterator[Any]:
    """JSON values in `text`: fenced blocks, the whole text, then each span from a bracket on."""
    for block in [*_FENCE.findall(text), text]:
        try:
            value = json.loads(block)
        except (ValueError, RecursionError):  # nesting too deep is not an answer either
            continue
        yield value
    decoder = json.JSONDecoder()
    i = 0
    while True:
        starts = [j for j in (text.find("{", i), text.find("[", i)) if j >= 0]
        if not starts:
            return
        i = min(starts)
        try:
            value, end = decoder.raw_decode(text, i)
        except RecursionError:  # every later start is inside the same too-deep nest
            return
        except ValueError:
            i += 1
            continue
        yield value
        i = end


def raw_boxes(text: str) -> list[tuple[list[float], str]]:
    """The boxes an answer gives, unscaled, each with where it came from: the JSON key it was
    under ("" for none, "named" for coordinate names), "loc" (Florence-2 tokens) or "pair"."""
    text = without_reasoning(text[:MAX_ANSWER_CHARS])  # a reasoning model's numbers are not boxes
    for value in _json_values(text):
        found: list[tuple[list[float], str]] = []
        _collect(value, found)
        if found:
            return found
    loc = [([float(g) for g in m.groups()], "loc") for m in _LOC_BOX.finditer(text)]
    if loc:
        return loc
    return [([float(g) for g in m.groups()], "pair") for m in _PAIR_BOX.finditer(text)]


def check_numbers(found: list[tuple[list[float], str]]) -> None:
    """Raise `BoxParseError` when a box of `raw_boxes` holds a number that is not finite."""
    for values, _ in found:
        if not all(math.isfinite(x) for x in values):
            shown = ", ".join("NaN" if x != x else f"{x:g}" for x in values)
            raise BoxParseError(f"a box holds a number that is no coordinate: [{shown}]")


def usable(reply: TeacherReply) -> bool:
    """Whether the current parser reads a grounding reply without a `BoxParseError`."""
    try:
        check_numbers(raw_boxes(reply.raw))  # the format and image size never break a reply
    except BoxParseError:
        return False
    return True


def _pixels(
    v: list[float], space: str, yx: bool, size: bool, width: int, height: int
) -> list[float]:
    """One box's numbers, read in `space` (y first when `yx`, `[x, y, w, h]` when `size`), as
    frame pixel xyxy."""
    x1, y1, x2, y2 = (v[1], v[0], v[3], v[2]) if yx else v
    if size:
        x2, y2 = x1 + x2, y1 + y2
    off, sx, sy = 0.0, 1.0, 1.0
    if space == "resized":
        rh, rw = smart_resize(height, width)
        sx, sy = width / rw, height / rh
    elif space == "0-1":
        sx, sy = width, height
    elif space in ("0-1000", "bins"):
        sx, sy = width / 1000, height / 1000
        off = 0.5 if space == "bins" else 0.0  # Florence-2 reads a bin at its centre
    return [(x1 + off) * sx, (y1 + off) * sy, (x2 + off) * sx, (y2 + off) * sy]


def _usable(values: np.ndarray, width: int, height: int) -> np.ndarray:
    """The ordered boxes, clipped, at least a pixel a side, without repeats, in their order."""
    ordered = (values[:, 2] > values[:, 0]) & (values[:, 3] > values[:, 1])
    boxes = np.clip(values[ordered], 0, [width, height, width, height])
    boxes = boxes[(boxes[:, 2] - boxes[:, 0] >= 1) & (boxes[:, 3] - boxes[:, 1] >= 1)]
    _, first = np.unique(boxes.round(1), axis=0, return_index=True)
    return boxes[np.sort(first)]


def _inside(values: np.ndarray, width: int, height: int) -> bool:
    """Whether every box lies on the frame, give or take MARGIN of a side."""
    side = np.array([width, height, width, height], np.float64)
    return bool(((values >= -MARGIN * side) & (values <= (1 + MARGIN) * side)).all())


def and_joined(names: list[str] | tuple[str, ...]) -> str:
    """'a, b and c'."""
    return " and ".join([", ".join(names[:-1]), names[-1]] if len(names) > 1 else names)


def _auto(found: list[tuple[list[float], str]], width: int, height: int) -> np.ndarray:
    """The boxes of the one reading that fits the frame, or every reading's if they agree."""
    layouts = (False, True) if any(key == "bbox" for _, key in found) else (False,)
    agreed: dict[bytes, np.ndarray] = {}
    names: list[str] = []
    for space in ("0-1", "pixels", "0-1000"):
        for size in layouts:
            read = []
            for v, key in found:
                if key == "box_2d":  # Gemini's, and only Gemini's
                    read.append(_pixels(v, "0-1000", True, False, width, height))
                elif key == "loc":  # Florence-2's bins
                    read.append(_pixels(v, "bins", False, False, width, height))
                else:  # Qwen2.5-VL's bbox_2d pixels are of its resized input
                    own = "resized" if space == "pixels" and key == "bbox_2d" else space
                    wh = size and key == "bbox"  # COCO's bbox is [x, y, w, h]
                    read.append(_pixels(v, own, False, wh, width, height))
            values = np.array(read, np.float64)
            boxes = _usable(values, width, height) if _inside(values, width, height) else None
            if boxes is not None and len(boxes):
                agreed.setdefault(boxes.round(1).tobytes(), boxes)
                names.append(space + (" as [x, y, w, h]" if size else ""))
    if len(agreed) > 1:
        raise AmbiguousBoxFormat(
            f"the box format is ambiguous: the numbers read as different boxes in "
            f"{and_joined(names)}; --grounder-box-format says which",
            tuple(names),
        )
    return next(iter(agreed.values()), np.zeros((0, 4)))


def parse_boxes(
    text: str, width: int, height: int, limit: int | None = None, box_format: str = "auto"
) -> np.ndarray:
    """(N, 4) float32 pixel xyxy boxes from a VLM's grounding answer, in its order, its numbers
    read as `box_format` (a name of BOX_FORMATS) says.

    Wrong-arity, reversed and degenerate (under a pixel a side once clipped to the image) boxes
    are dropped, so are repeats; at most `limit`. Garbage gives (0, 4); a box with a number past
    float range (NaN, inf, 1e400, a 400-digit integer) raises `BoxParseError`. Under `auto`, an
    answer whose readings give different boxes raises `AmbiguousBoxFormat`.
    """
    fmt = BOX_FORMATS[box_format]
    found = raw_boxes(text)
    check_numbers(found)
    if not found:
        return empty_boxes()
    if fmt.space == "auto":
        boxes = _auto(found, width, height)
    else:
        yx = [fmt.yx and key != _NAMED for _, key in found]  # names say which is x
        read = [_pixels(v, fmt.space, y, False, width, height) for (v, _), y in zip(found, yx)]
        boxes = _usable(np.array(read, np.float64), width, height)
    return boxes[:limit].astype(np.float32)
