"""The teacher: a VLM that names what is on the floor and a grounder that boxes it."""

from __future__ import annotations

from vlmvac.teacher.base import (
    AmbiguousBoxFormat,
    BreakerOpen,
    DayStopped,
    Grounder,
    GrounderError,
    GroundingFailed,
    NoBox,
    OverBudget,
    Teacher,
    TeacherBadReply,
    TeacherBadRequest,
    TeacherError,
    TeacherFailed,
    TeacherRateLimited,
    TeacherRefused,
    TeacherReply,
    TeacherServerError,
    TeacherStopped,
    TeacherTimeout,
    TeacherUnavailable,
    TeacherUnreachable,
    TeacherWaitTooLong,
)
from vlmvac.teacher.boxes import BOX_FORMATS, parse_boxes
from vlmvac.teacher.cache import CachedTeacher, ReplyCache, cache_key
from vlmvac.teacher.label import to_label
from vlmvac.teacher.openai_vlm import OpenAIVLM
from vlmvac.teacher.owlvit import DEFAULT_MODEL, OwlViTGrounder
from vlmvac.teacher.parse import AnswerParseError, ParsedAnswer, parse_answer
from vlmvac.teacher.prompt import PROMPT_TEMPLATE, PROMPT_VERSION, render_prompt
from vlmvac.teacher.query import TeacherResult, query_frames, summarize
from vlmvac.teacher.simulated import SimulatedVLM, canonical_item
from vlmvac.teacher.simulated_ground import SimulatedGrounder
from vlmvac.teacher.throttle import Throttle, ThrottledTeacher, throttled
from vlmvac.teacher.vlm_ground import VLMGrounder

__all__ = [
    "BOX_FORMATS",
    "PROMPT_TEMPLATE",
    "PROMPT_VERSION",
    "DEFAULT_MODEL",
    "AmbiguousBoxFormat",
    "AnswerParseError",
    "BreakerOpen",
    "CachedTeacher",
    "DayStopped",
    "Grounder",
    "GrounderError",
    "GroundingFailed",
    "NoBox",
    "OpenAIVLM",
    "OverBudget",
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
    "TeacherBadReply",
    "TeacherBadRequest",
    "TeacherRefused",
    "TeacherServerError",
    "TeacherStopped",
    "TeacherUnavailable",
    "TeacherUnreachable",
    "TeacherWaitTooLong",
    "Throttle",
    "ThrottledTeacher",
    "VLMGrounder",
    "cache_key",
    "canonical_item",
    "parse_answer",
    "parse_boxes",
    "query_frames",
    "render_prompt",
    "summarize",
    "throttled",
    "to_label",
]
