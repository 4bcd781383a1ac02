"""A hook that holds each request a teacher sends inside a caller's context manager.

The library never throttles on its own: a caller (e.g. `vlmvac_flows`, with a Prefect global
concurrency limit shared by a whole fleet) passes a factory of context managers, and every
request the teacher sends is made inside one of them. Replies from the reply cache send nothing,
so they never wait for a slot.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager
from typing import Any

from vlmvac.teacher.base import Teacher, TeacherReply
from vlmvac.teacher.cache import CachedTeacher
from vlmvac.types import Frame

Throttle = Callable[[], AbstractContextManager[Any]]


class ThrottledTeacher:
    """Wraps a teacher: each `ask` runs inside a fresh `throttle()` context."""

    def __init__(self, teacher: Teacher, throttle: Throttle):
        self.teacher = teacher
        self.throttle = throttle
        self.name = teacher.name

    def __getattr__(self, name: str) -> Any:
        # model, prompt_version, base_url...: whatever the wrapped teacher says about itself
        if name == "teacher":  # not set yet (e.g. while unpickling): never recurse
            raise AttributeError(name)
        return getattr(self.teacher, name)

    def __repr__(self) -> str:
        return f"ThrottledTeacher({self.teacher!r})"

    def ask(self, frame: Frame) -> TeacherReply:
        """The wrapped teacher's reply, asked while holding one `throttle()` context."""
        with self.throttle():
            return self.teacher.ask(frame)


def throttled(teacher: Teacher, throttle: Throttle | None) -> Teacher:
    """`teacher` with every request it sends inside `throttle()` (None: `teacher` itself).

    Behind a `CachedTeacher`, the throttle goes under the cache, so a cache hit takes no slot.
    """
    if throttle is None:
        return teacher
    if isinstance(teacher, CachedTeacher):
        return CachedTeacher(ThrottledTeacher(teacher.teacher, throttle), teacher.cache)
    return ThrottledTeacher(teacher, throttle)
