"""A grounder that asks the teacher's own VLM for the item's boxes.

The prompt asks for JSON pixel boxes `{"boxes": [[x1, y1, x2, y2], ...]}`; models answer in their
own trained conventions anyway, which `vlmvac.teacher.boxes` reads.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

import numpy as np

from vlmvac.teacher.base import AmbiguousBoxFormat, NoBox, Teacher, TeacherBadReply
from vlmvac.teacher.boxes import (
    BOX_FORMATS,
    BoxParseError,
    and_joined,
    family_format,
    parse_boxes,
    smart_resize,
    usable,
)
from vlmvac.teacher.cache import CachedTeacher, ReplyCache
from vlmvac.teacher.parse import NONE_ITEM, normalise_item
from vlmvac.teacher.throttle import Throttle, throttled
from vlmvac.types import Frame, empty_boxes

log = logging.getLogger(__name__)

# The parser's names its callers know it by, beside the grounder.
__all__ = ["BOX_FORMATS", "BoxParseError", "VLMGrounder", "parse_boxes", "smart_resize"]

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


_WARNED: set[str] = set()  # runs told that their answers are ambiguous
_WARNED_LOCK = threading.Lock()


def render_ground_prompt(item: str, count: int, width: int, height: int) -> str:
    """The grounding question for `item` (at most `count` boxes) in a width x height image."""
    return GROUND_PROMPT_TEMPLATE.format(item=item, count=count, width=width, height=height)


class VLMGrounder:
    """Asks the teacher's VLM (any client with `asking`, e.g. `OpenAIVLM`) to box the item.

    The question goes out like the teacher's (same endpoint, model, key, timeout, retries),
    inside `throttle` and behind `cache` (keyed by image, item and count). The answer's numbers
    are read as `box_format` (a name of BOX_FORMATS) says. Boxes come best first as the model
    listed them, all scored 1. An answer without a usable box raises `NoBox`, which names what
    the model said (`AmbiguousBoxFormat` under auto, told once per `run` in a warning too); a
    transport failure raises the `TeacherError`.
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
        box_format: str = "auto",
        run: str = "",
    ):
        if box_format not in BOX_FORMATS:
            raise ValueError(
                f"unknown box format {box_format!r}; choose from {', '.join(BOX_FORMATS)}"
            )
        self.vlm = vlm
        self.cache = cache
        self.throttle = throttle
        self.max_boxes = int(max_boxes)
        self.box_format = box_format
        if box_format == "auto":  # the model's own name may declare its family's format
            self.box_format = family_format(getattr(vlm, "model", "")) or "auto"
        self.run = run or f"grounder-{id(self)}"  # whom the ambiguity warning is given once

    def __repr__(self) -> str:
        return f"VLMGrounder({self.vlm!r}, cache={self.cache!r}, box_format={self.box_format!r})"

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
        said = reply.raw if len(reply.raw) <= 200 else reply.raw[:200] + "..."
        try:
            boxes = parse_boxes(reply.raw, w, h, n, self.box_format)
        except AmbiguousBoxFormat as e:
            self._warn_once(frame, e)
            raise AmbiguousBoxFormat(f"{e} (the grounder's answer {said!r})", e.readings) from None
        except BoxParseError as e:
            raise TeacherBadReply(f"the grounder's answer is not a box list: {e}") from None
        if not len(boxes):
            raise NoBox(f"no usable box for {item!r} in the grounder's answer {said!r}")
        return boxes, np.ones(len(boxes), np.float32)

    def _warn_once(self, frame: Frame, e: AmbiguousBoxFormat) -> None:
        """One warning line per run: its answers get no box until the format is declared."""
        with _WARNED_LOCK:
            if self.run in _WARNED:
                return
            _WARNED.add(self.run)
        *others, last = [name for name in BOX_FORMATS if name != "auto"]
        names = f"{', '.join(others)} or {last}"
        log.warning(
            "the VLM grounder cannot tell how %s writes boxes (frame %r reads as different boxes "
            "in %s): its answers get no box (no_box) until --grounder-box-format names the "
            "format: %s (docs/real-teachers.md)",
            getattr(self.vlm, "model", "the model"),
            frame.frame_id,
            and_joined(e.readings),
            names,
        )
