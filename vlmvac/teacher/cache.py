"""A disk cache of teacher replies keyed by (image sha256, prompt version, model)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from dataclasses import replace
from pathlib import Path

import numpy as np

from vlmvac.pool.images import atomic_write_bytes, image_sha
from vlmvac.teacher.base import Teacher, TeacherReply
from vlmvac.teacher.prompt import PROMPT_VERSION
from vlmvac.types import Frame

log = logging.getLogger(__name__)


def cache_key(image: np.ndarray, prompt_version: str, model: str) -> str:
    """The cache key of one question: a hex digest of (image sha256, prompt version, model)."""
    text = json.dumps([image_sha(image), prompt_version, model])
    return hashlib.sha256(text.encode()).hexdigest()


class ReplyCache:
    """One JSON file per key under `root` (`root/ab/abcdef....json`), written atomically."""

    def __init__(self, root: Path | str):
        self.root = Path(root)

    def __repr__(self) -> str:
        return f"ReplyCache({str(self.root)!r})"

    def path(self, key: str) -> Path:
        """The file that holds `key`."""
        if not key or not all(c in "0123456789abcdef" for c in key):
            raise ValueError(f"cache keys are lower-case hex digests, got {key!r}")
        return self.root / key[:2] / f"{key}.json"

    def get(self, key: str) -> TeacherReply | None:
        """The stored reply, or None when absent or unreadable (a corrupt file is a miss)."""
        p = self.path(key)
        try:
            data = json.loads(p.read_text())
            names = {f.name for f in dataclasses.fields(TeacherReply)}
            return TeacherReply(**{k: v for k, v in data.items() if k in names})
        except FileNotFoundError:
            return None
        except (OSError, ValueError, TypeError) as e:
            log.warning("ignoring unreadable cache entry %s: %s", p, e)
            return None

    def put(self, key: str, reply: TeacherReply) -> None:
        """Store `reply` (temp file + os.replace, so readers never see half a file)."""
        data = json.dumps(dataclasses.asdict(replace(reply, cached=False)), ensure_ascii=False)
        atomic_write_bytes(self.path(key), data.encode("utf-8"))

    def __len__(self) -> int:
        return sum(1 for _ in self.root.glob("*/*.json"))


class CachedTeacher:
    """Wraps a teacher: a frame already asked (same pixels, prompt version, model) is not re-asked.

    Unparseable answers are cached too (at temperature 0 asking again gives the same); transport
    failures are not.
    """

    def __init__(self, teacher: Teacher, cache: ReplyCache):
        self.teacher = teacher
        self.cache = cache
        self.name = teacher.name
        self.model = getattr(teacher, "model", teacher.name)
        self.prompt_version = getattr(teacher, "prompt_version", PROMPT_VERSION)

    def __repr__(self) -> str:
        return f"CachedTeacher({self.teacher!r}, {self.cache!r})"

    def ask(self, frame: Frame) -> TeacherReply:
        """The stored reply (cached=True; its original latency and tokens kept) or a fresh one."""
        key = cache_key(frame.image, self.prompt_version, self.model)
        hit = self.cache.get(key)
        if hit is not None:
            return replace(hit, cached=True)
        reply = self.teacher.ask(frame)
        self.cache.put(key, reply)
        return reply
