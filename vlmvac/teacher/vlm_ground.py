"""A grounder that asks the teacher's own VLM for the item's boxes, and a lenient box parser.

The prompt asks for JSON pixel boxes `{"boxes": [[x1, y1, x2, y2], ...]}`; models answer in their
own trained conventions anyway, so the parser also reads Qwen2.5-VL's `bbox_2d` (pixels of the
image as the model saw it), Gemini's `box_2d` ([ymin, xmin, ymax, xmax] on 0-1000), boxes
normalised to 0-1 or 0-1000, corner or size keys, Qwen2-VL's `(x1,y1),(x2,y2)` box tokens and
Florence-2's `<loc_N>` bins.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterator
from typing import Any

import numpy as np

from vlmvac.teacher.base import NoBox, Teacher, TeacherBadReply, TeacherReply
from vlmvac.teacher.cache import CachedTeacher, ReplyCache
from vlmvac.teacher.parse import NONE_ITEM, normalise_item, without_reasoning
from vlmvac.teacher.throttle import Throttle, throttled
from vlmvac.types import Frame, empty_boxes

GROUND_PROMPT_VERSION = "vlmvac-ground-v1"

GROUND_PROMPT_TEMPLATE = (
    "You are the eyes of a robot vacuum cleaner. The image is what its floor camera sees; it is "
    "{width} pixels wide and {height} pixels high.\n"
    "Find the {item} on the floor (at most {count}) and give a bounding box for each one.\n"
    "Answer with JSON only, in exactly this format:\n"
    '{{"boxes": [[x1, y1, x2, y2]]}}\n'
    "one [x1, y1, x2, y2] per object, in pixels of this image: (x1, y1) is the top-left corner "
    "and (x2, y2) the bottom-right corner, x counted from the left edge (0 to {width}) and y from "
    "the top edge (0 to {height}).\n"
    'If you cannot see any {item}, answer {{"boxes": []}}.'
)

MAX_ANSWER_CHARS = 8000  # far more than any box list; longer text is not an answer
_CORNERS = (("x1", "y1", "x2", "y2"), ("xmin", "ymin", "xmax", "ymax"))
_CORNERS += (("left", "top", "right", "bottom"), ("x_min", "y_min", "x_max", "y_max"))
_SIZES = (("x", "y", "width", "height"), ("x", "y", "w", "h"))
_XYXY_KEYS = ("bbox_2d", "bbox", "box", "bounding_box", "coordinates", "coords")
_YXYX_KEYS = ("box_2d",)  # Gemini
_NUM = r"-?\d+(?:\.\d+)?"
_PAIR_BOX = re.compile(
    rf"\(\s*({_NUM})\s*,\s*({_NUM})\s*\)\s*,?\s*\(\s*({_NUM})\s*,\s*({_NUM})\s*\)"
)
_LOC_BOX = re.compile(r"<loc_(\d+)>\s*<loc_(\d+)>\s*<loc_(\d+)>\s*<loc_(\d+)>")
_FENCE = re.compile(r"```(?:json|JSON)?\s*(.*?)```", re.DOTALL)


def render_ground_prompt(item: str, count: int, width: int, height: int) -> str:
    """The grounding question for `item` (at most `count` boxes) in a width x height image."""
    return GROUND_PROMPT_TEMPLATE.format(item=item, count=count, width=width, height=height)


class BoxParseError(ValueError):
    """A grounding answer whose box holds a number no coordinate can be (NaN, infinite, past
    float range): the reply is broken, not an answer that there is no box."""


def _number(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        return float(v)
    except OverflowError:  # an integer past float range, e.g. 400 digits
        return math.inf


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


def _collect(value: Any, out: list[tuple[list[float], bool]], yx: bool = False, depth: int = 0):
    """Every box in a JSON value as (numbers, y-first) pairs, in the order they appear."""
    if depth > 8:
        return
    four = _four(value)
    if four is not None:
        out.append((four, yx))
        return
    if isinstance(value, list):
        for v in value:
            _collect(v, out, yx, depth + 1)
        return
    if not isinstance(value, dict):
        return
    low = {str(k).lower(): v for k, v in value.items()}
    for key in _YXYX_KEYS + _XYXY_KEYS:
        if key in low:
            _collect(low[key], out, key in _YXYX_KEYS, depth + 1)
            return
    keyed = _from_keys(value)
    if keyed is not None:
        out.append((keyed, False))
        return
    for v in value.values():
        _collect(v, out, yx, depth + 1)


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


def raw_boxes(text: str) -> tuple[list[tuple[list[float], bool]], str]:
    """The boxes an answer gives, unscaled, with the convention they came in:
    "json" (pixels, 0-1 or 0-1000: the numbers say which), "pairs" (the same) or "bins" (0-999)."""
    text = without_reasoning(text[:MAX_ANSWER_CHARS])  # a reasoning model's numbers are not boxes
    for value in _json_values(text):
        found: list[tuple[list[float], bool]] = []
        _collect(value, found)
        if found:
            return found, "json"
    loc = [([float(g) for g in m.groups()], False) for m in _LOC_BOX.finditer(text)]
    if loc:
        return loc, "bins"
    pairs = [([float(g) for g in m.groups()], False) for m in _PAIR_BOX.finditer(text)]
    return pairs, "pairs"


def check_numbers(found: list[tuple[list[float], bool]]) -> None:
    """Raise `BoxParseError` when a box of `raw_boxes` holds a number that is not finite."""
    for values, _ in found:
        if not all(math.isfinite(x) for x in values):
            shown = ", ".join("NaN" if x != x else f"{x:g}" for x in values)
            raise BoxParseError(f"a box holds a number that is no coordinate: [{shown}]")


def usable(reply: TeacherReply) -> bool:
    """Whether the current parser reads a grounding reply without a `BoxParseError`."""
    try:
        parse_boxes(reply.raw, 1, 1)  # the image size scales boxes, it never breaks a reply
    except BoxParseError:
        return False
    return True


def _scale(values: np.ndarray, yx: np.ndarray, kind: str, width: int, height: int) -> float:
    """The coordinate range the boxes were given in: 1 (normalised), 1000 or 0 (pixels)."""
    if kind == "bins":
        return 1000.0
    top = float(values.max()) if values.size else 0.0
    if top <= 1.0:
        return 1.0
    # Pixels were asked for; numbers far past the image cannot be pixels (a box may overshoot a
    # little). Gemini's box_2d is always 0-1000.
    if yx.any() or (max(width, height) * 1.25 < top <= 1000.0):
        return 1000.0
    return 0.0


def parse_boxes(text: str, width: int, height: int, limit: int | None = None) -> np.ndarray:
    """(N, 4) float32 pixel xyxy boxes from a VLM's grounding answer, in its order.

    Wrong-arity, reversed and degenerate (under a pixel a side once clipped to the image) boxes
    are dropped, so are repeats; at most `limit`. Garbage gives (0, 4); a box with a number past
    float range (NaN, inf, 1e400, a 400-digit integer) raises `BoxParseError`.
    """
    found, kind = raw_boxes(text)
    check_numbers(found)
    if not found:
        return empty_boxes()
    values = np.array([v for v, _ in found], np.float64)
    yx = np.array([y for _, y in found], bool)
    values[yx] = values[yx][:, [1, 0, 3, 2]]
    scale = _scale(values, yx, kind, width, height)
    if scale:
        values = values * np.array([width, height, width, height]) / scale
    ordered = (values[:, 2] > values[:, 0]) & (values[:, 3] > values[:, 1])
    boxes = np.clip(values[ordered], 0, [width, height, width, height])
    boxes = boxes[(boxes[:, 2] - boxes[:, 0] >= 1) & (boxes[:, 3] - boxes[:, 1] >= 1)]
    _, first = np.unique(boxes.round(1), axis=0, return_index=True)
    boxes = boxes[np.sort(first)]
    return boxes[:limit].astype(np.float32)


class VLMGrounder:
    """Asks the teacher's VLM (any client with `asking`, e.g. `OpenAIVLM`) to box the item.

    The question goes out like the teacher's (same endpoint, model, key, timeout, retries),
    inside `throttle` and behind `cache` (keyed by image, item and count). Boxes come best
    first as the model listed them, all scored 1. An answer without a usable box raises
    `NoBox`, which names what the model said; a transport failure raises the `TeacherError`.
    """

    name = "vlm"
    concurrent = True  # a network request: it goes out from the teacher's worker threads
    needs_key = True  # the teacher's endpoint and key

    def __init__(
        self,
        vlm: Any,
        cache: ReplyCache | None = None,
        throttle: Throttle | None = None,
        max_boxes: int = 20,
    ):
        self.vlm = vlm
        self.cache = cache
        self.throttle = throttle
        self.max_boxes = int(max_boxes)

    def __repr__(self) -> str:
        return f"VLMGrounder({self.vlm!r}, cache={self.cache!r})"

    def asker(self, item: str, count: int, width: int, height: int) -> Teacher:
        """The teacher-like client that asks for `count` boxes of `item`."""
        prompt = render_ground_prompt(item, count, width, height)
        version = f"{GROUND_PROMPT_VERSION}|{item}|{count}"  # the reply cache keys on it
        client = self.vlm.asking(prompt, version, max_tokens=80 + 30 * count)
        # a stored reply the current parser cannot read is asked again (the server may be fixed)
        cached = client if self.cache is None else CachedTeacher(client, self.cache, usable)
        return throttled(cached, self.throttle)

    def ground(self, frame: Frame, item: str, count: int) -> tuple[np.ndarray, np.ndarray]:
        """Up to max(count, 1) boxes (float32 pixel xyxy) and their scores, best first."""
        if normalise_item(item) == NONE_ITEM:
            return empty_boxes(), np.zeros((0,), np.float32)
        h, w = frame.image.shape[:2]
        n = min(max(int(count), 1), self.max_boxes)
        reply = self.asker(item, n, w, h).ask(frame)
        try:
            boxes = parse_boxes(reply.raw, w, h, n)
        except BoxParseError as e:
            raise TeacherBadReply(f"the grounder's answer is not a box list: {e}") from None
        if not len(boxes):
            said = reply.raw if len(reply.raw) <= 200 else reply.raw[:200] + "..."
            raise NoBox(f"no usable box for {item!r} in the grounder's answer {said!r}")
        return boxes, np.ones(len(boxes), np.float32)
