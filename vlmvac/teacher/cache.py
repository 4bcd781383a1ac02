"""A disk cache of teacher replies keyed by (image sha256, prompt version, model, endpoint)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from vlmvac.pool.images import image_sha
from vlmvac.storage.cache import JsonCache, json_key
from vlmvac.teacher.base import Teacher, TeacherReply
from vlmvac.teacher.prompt import PROMPT_VERSION
from vlmvac.types import Frame


def cache_key(
    image: np.ndarray, prompt_version: str, model: str, endpoint: str | None = None
) -> str:
    """The cache key of one question: a digest of (image sha256, prompt version, model, endpoint).

    `endpoint` is the base URL (None: the SDK's default, OpenAI), so two servers serving a model
    of one name never share replies.
    """
    parts = (image_sha(image), prompt_version, model)
    return json_key(*parts, *([endpoint.rstrip("/")] if endpoint else []))


class ReplyCache(JsonCache):
    """Teacher replies, one JSON file per key under `root` (`root/ab/abcdef....json`)."""

    def __repr__(self) -> str:
        return f"ReplyCache({str(self.root)!r})"

    def get(self, key: str) -> TeacherReply | None:
        """The stored reply, or None when absent or unreadable (a corrupt file is a miss)."""
        data = super().get(key)
        if not isinstance(data, dict):
            return None
        names = {f.name for f in dataclasses.fields(TeacherReply)}
        try:
            return TeacherReply(**{k: v for k, v in data.items() if k in names})
        except TypeError:  # a required field is missing
            return None

    def put(self, key: str, reply: TeacherReply) -> None:
        """Store `reply` (temp file + os.replace, so readers never see half a file)."""
        super().put(key, dataclasses.asdict(replace(reply, cached=False)))


class CachedTeacher:
    """Wraps a teacher: a frame already asked (same pixels, prompt version, model and endpoint)
    is not re-asked.

    Unparseable answers are cached too (at temperature 0 asking again gives the same); transport
    failures and garbage (an empty or HTML 200, which the teacher raises as `TeacherBadReply`)
    are not. A stored reply for which `usable` says False is data, not a verdict: it is asked
    again, and the new reply replaces it.
    """

    def __init__(
        self,
        teacher: Teacher,
        cache: ReplyCache,
        usable: Callable[[TeacherReply], bool] | None = None,
    ):
        self.teacher = teacher
        self.cache = cache
        self.usable = usable
        self.name = teacher.name
        self.model = getattr(teacher, "model", teacher.name)
        self.prompt_version = getattr(teacher, "prompt_version", PROMPT_VERSION)
        self.endpoint = getattr(teacher, "base_url", None)

    def __repr__(self) -> str:
        return f"CachedTeacher({self.teacher!r}, {self.cache!r})"

    def ask(self, frame: Frame) -> TeacherReply:
        """The stored reply (cached=True; its original latency and tokens kept) or a fresh one,
        with the teacher's key masked in either."""
        key = cache_key(frame.image, self.prompt_version, self.model, self.endpoint)
        hit = self.cache.get(key)
        if hit is not None and (self.usable is None or self.usable(hit)):
            # a cache written before replies were masked may still hold the key
            return replace(self._redacted(hit), cached=True)
        reply = self._redacted(self.teacher.ask(frame))
        self.cache.put(key, reply)
        return reply

    def _redacted(self, reply: TeacherReply) -> TeacherReply:
        """`reply` with its text masked by the teacher's `redact` (a teacher without one: as is)."""
        redact = getattr(self.teacher, "redact", None)
        if redact is None:
            return reply
        return replace(reply, raw=redact(reply.raw), model=redact(reply.model))
