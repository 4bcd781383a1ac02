"""A run's settings that belong to one backend, grouped as RunConfig's nested fields.

Each group is a frozen dataclass whose fields carry their help and checks in `metadata`, as
RunConfig's own do. A field's option (its CLI flag, its key in a stored config and in a flow's
parameters) is the group's `PREFIX` plus its name unless its metadata names another
(`option`): `RunConfig().simulated.profile` is `--teacher-profile` and `teacher_profile`, so
flags and stored configs read as they did before the groups.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

from vlmvac.endpoints import url_problem
from vlmvac.fieldcheck import ConfigError, check_field
from vlmvac.printable import escape_controls

HOUR, WEEK = 3600.0, 7 * 24 * 3600.0
# vlmvac.student.yolo_recipe.RECIPES' names (a test holds them equal; config loads no torch)
YOLO_RECIPES = ("nightly", "ultralytics", "nightly-frozen")
DEVICES = ("cpu", "cuda")
# How the VLM grounder reads a box's numbers (vlmvac.teacher.boxes.BOX_FORMATS says each).
GROUNDER_BOX_FORMATS = ("auto", "pixels", "0-1000", "0-1", "resized")
GROUNDER_BOX_FORMATS += ("qwen2-vl", "qwen2.5-vl", "gemini", "florence-2", "gpt-4o")
SECRET_NAME_RE = re.compile(r"[a-z0-9-]*")  # what Prefect takes as a block's name ("": none)
# The simulated teacher's error scale: the largest rate of every profile (0.3) times this stays
# a probability; past it rates clip at 1 and every answer errs the same way.
MAX_ERROR_SCALE = 3.0


def opt(default: Any, help: str, **checks: Any) -> Any:
    """A field with its help and checks (`ge`, `gt`, `le`, `choices`) in its metadata."""
    if callable(default):
        return field(default_factory=default, metadata={"help": help, **checks})
    return field(default=default, metadata={"help": help, **checks})


class Settings:
    """A group's options: each field checked as its option, by the option's name."""

    PREFIX: ClassVar[str] = ""

    @classmethod
    def option_names(cls) -> dict[str, str]:
        """Each field's option name: {"teacher_profile": "profile", ...}."""
        return {f.metadata.get("option", cls.PREFIX + f.name): f.name for f in fields(cls)}

    def __post_init__(self) -> None:
        for option, name in self.option_names().items():
            f = self.__dataclass_fields__[name]
            check_field(option, getattr(self, name), f.metadata)


@dataclass(frozen=True)
class EndpointSettings(Settings):
    """The OpenAI-compatible endpoint: the openai teacher, the vlm grounder, the openai embedder."""

    PREFIX: ClassVar[str] = "teacher_"

    model: str = opt("gpt-4o", "model name sent to the OpenAI-compatible endpoint")
    base_url: str | None = opt(
        None, "OpenAI-compatible endpoint, e.g. http://localhost:11434/v1 (default: OpenAI)"
    )
    # 20 s is 4x or more a GPT-4o one-image answer; with two tries a frame and the breaker at 5
    # of 4 in flight, a dead teacher fails a day in two waves of 2 x 20 + 1 s (README).
    timeout_s: float = opt(
        20.0,
        "deadline on each request to the VLM teacher, connect plus every byte of the reply "
        "(seconds); one frame's tries and waits together end within 2 x this + 5",
        gt=0.0,
        le=HOUR,
        results=False,
    )
    api_key_secret: str | None = opt(
        None, "name of a Prefect Secret block holding the API key (for deployments)", results=False
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        why = None if self.base_url is None else url_problem(self.base_url)
        if why:
            raise ConfigError("teacher_base_url", why)
        secret = self.api_key_secret
        if secret is not None and not SECRET_NAME_RE.fullmatch(secret):
            raise ConfigError(
                "teacher_api_key_secret",
                f"bad Secret block name '{escape_controls(secret)}': Prefect's block names hold "
                "lowercase letters, digits and '-' only",
            )


@dataclass(frozen=True)
class EmbedderSettings(Settings):
    """The embedders' own settings: the openai embedder's model (at the endpoint's URL)."""

    PREFIX: ClassVar[str] = "embedder_"

    model: str = opt(
        "text-embedding-3-small",
        "model for --embedder openai (text-embedding-3-small, text-embedding-ada-002)",
    )


@dataclass(frozen=True)
class SimulatedSettings(Settings):
    """The simulated teacher's error model (`--teacher simulated`)."""

    PREFIX: ClassVar[str] = "teacher_"

    error_rate: float = opt(0.03, "simulated teacher: fraction of wrong answers", ge=0.0, le=0.8)
    profile: str = opt(
        "default",
        "simulated teacher's error model (docs/teacher.md): default (misses, loose boxes, "
        "false positives, look-alikes, free-form names, miscounts, hallucinations, at cited or "
        "conservative rates, half of them systematic per item and floor), paper (default's "
        "grounding, naming errors scaled to the paper's measured 93% cluster purity with "
        "GPT-4o) or oracle (answers from the truth with only --teacher-error-rate's mistakes, "
        "an ablation)",
        choices=("default", "paper", "oracle"),
    )
    error_scale: float = opt(
        1.0,
        "simulated teacher: every rate of --teacher-profile times this (0: the oracle's answers)",
        ge=0.0,
        le=MAX_ERROR_SCALE,
    )


@dataclass(frozen=True)
class GrounderSettings(Settings):
    """The grounders' own settings: OWL-ViT's weights, the VLM grounder's box numbers."""

    PREFIX: ClassVar[str] = "grounder_"

    model: str | None = opt(None, "local folder (or HF cache id) of the OWL-ViT/OWLv2 weights")
    box_format: str = opt(
        "auto",
        "how the VLM grounder reads the numbers of a box (docs/real-teachers.md): pixels (of the "
        "frame sent), 0-1000, 0-1, resized (pixels of the model's resized input), a model "
        "family's own (qwen2-vl, qwen2.5-vl, gemini, florence-2, gpt-4o), or auto: the family "
        "--teacher-model's name names, else only what the answer settles itself (an answer "
        "that reads as different boxes in pixels and 0-1000 gets no box, no_box, and the run "
        "one warning)",
        choices=GROUNDER_BOX_FORMATS,
    )


@dataclass(frozen=True)
class YoloSettings(Settings):
    """The YOLOv8n student's settings (`--student yolov8n`)."""

    PREFIX: ClassVar[str] = "yolo_"

    recipe: str = opt(
        "nightly",
        "how yolov8n trains each night: nightly (no warm-up, a step per batch, no mosaic; "
        "chosen by the study in docs/results.md), ultralytics (its own defaults, made for 100+ "
        "epochs on COCO) or nightly-frozen (nightly with the backbone frozen)",
        choices=YOLO_RECIPES,
    )
    device: str = opt(
        "cpu", "torch device for YOLOv8n (cpu or cuda)", choices=DEVICES, option="device"
    )


def group(cls: type[Settings], help: str) -> Any:
    """RunConfig's field holding one backend's settings (`cls`, defaults unless given)."""
    return field(default_factory=cls, metadata={"help": help, "group": cls})
