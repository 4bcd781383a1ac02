"""The teacher: a VLM that names what is on the floor and a grounder that boxes it."""

from __future__ import annotations

from pathlib import Path

from vlmvac.teacher.base import (
    Grounder,
    GrounderError,
    Teacher,
    TeacherError,
    TeacherFailed,
    TeacherRateLimited,
    TeacherReply,
    TeacherTimeout,
)
from vlmvac.teacher.cache import CachedTeacher, ReplyCache, cache_key
from vlmvac.teacher.label import to_label
from vlmvac.teacher.openai_vlm import OpenAIVLM
from vlmvac.teacher.owlvit import DEFAULT_MODEL, OwlViTGrounder
from vlmvac.teacher.parse import AnswerParseError, ParsedAnswer, parse_answer
from vlmvac.teacher.prompt import PROMPT_TEMPLATE, PROMPT_VERSION, render_prompt
from vlmvac.teacher.query import TeacherResult, query_frames, summarize
from vlmvac.teacher.simulated import SimulatedGrounder, SimulatedVLM, canonical_item

TEACHERS = ("simulated", "openai")
GROUNDERS = ("simulated", "owlvit")

__all__ = [
    "PROMPT_TEMPLATE",
    "PROMPT_VERSION",
    "AnswerParseError",
    "CachedTeacher",
    "Grounder",
    "GrounderError",
    "OpenAIVLM",
    "OwlViTGrounder",
    "ParsedAnswer",
    "ReplyCache",
    "SimulatedGrounder",
    "SimulatedVLM",
    "Teacher",
    "TeacherError",
    "TeacherFailed",
    "TeacherRateLimited",
    "TeacherReply",
    "TeacherResult",
    "TeacherTimeout",
    "cache_key",
    "canonical_item",
    "make_grounder",
    "make_teacher",
    "parse_answer",
    "query_frames",
    "render_prompt",
    "summarize",
    "to_label",
]


# Simulation-only knobs that callers pass whatever the backend (e.g. from RunConfig): real
# backends ignore them rather than fail.
_SIM_ONLY_TEACHER = ("seed", "error_rate")
_SIM_ONLY_GROUNDER = ("seed", "jitter")


def make_teacher(name: str, cache_dir: Path | str | None = None, **kw) -> Teacher:
    """A teacher by name ("simulated" | "openai"), behind a reply cache when `cache_dir` is set."""
    if name == "simulated":
        teacher: Teacher = SimulatedVLM(**kw)
    elif name == "openai":
        teacher = OpenAIVLM(**{k: v for k, v in kw.items() if k not in _SIM_ONLY_TEACHER})
    else:
        raise ValueError(f"unknown teacher {name!r}; choose from {', '.join(TEACHERS)}")
    return CachedTeacher(teacher, ReplyCache(cache_dir)) if cache_dir is not None else teacher


def make_grounder(name: str, **kw) -> Grounder:
    """A grounder by name ("simulated" | "owlvit": model_path, device, box_threshold)."""
    if name == "simulated":
        return SimulatedGrounder(**kw)
    if name in ("owlvit", "owlv2"):
        kw = {k: v for k, v in kw.items() if k not in _SIM_ONLY_GROUNDER}
        kw.setdefault("model_path", DEFAULT_MODEL)
        return OwlViTGrounder(**kw)
    raise ValueError(f"unknown grounder {name!r}; choose from {', '.join(GROUNDERS)}")
