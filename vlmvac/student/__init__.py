"""The student: the built-in detector (or YOLOv8n), the run's base, and nightly checkpoints."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from vlmvac.config import RunConfig
from vlmvac.errors import ClearError, UsageError
from vlmvac.registry import Registry
from vlmvac.storage import (
    StoragePath,
    local_copy,
    location,
    scratch_file,
    space_checked,
    upload_file,
)
from vlmvac.student.base import Student
from vlmvac.student.builtin import BuiltinStudent
from vlmvac.student.pretrain import BUILTIN_RECIPE, BaseRecipe, PretrainSpec
from vlmvac.student.pretrain import ensure_base as ensure_pretrained
from vlmvac.student.train import TrainStats
from vlmvac.student.yolo import YoloStudent
from vlmvac.student.yolo_pretrain import YOLO_RECIPE

__all__ = [
    "BASES",
    "STUDENTS",
    "BuiltinStudent",
    "Student",
    "TrainStats",
    "base_dir",
    "base_spec",
    "checkpoint_path",
    "ensure_base",
    "load_student",
    "make_student",
    "save_student",
]

# A student is its class (`from_config`, `load`, `config_problem`); YoloStudent loads ultralytics
# only when one is made.
STUDENTS: Registry[type[Student]] = Registry("student", builtin=BuiltinStudent, yolov8n=YoloStudent)
# How each student's pretrained base is made (a student without one runs from --base scratch or
# its --student-weights).
BASES: Registry[BaseRecipe] = Registry(
    "pretrained base", builtin=BUILTIN_RECIPE, yolov8n=YOLO_RECIPE
)


def base_spec(cfg: RunConfig) -> PretrainSpec:
    """The pretraining that makes the run's base (shared by every seed and method)."""
    return PretrainSpec(
        image_size=cfg.image_size, frames=cfg.pretrain_frames, epochs=cfg.pretrain_epochs
    )


def base_dir(cfg: RunConfig) -> StoragePath:
    """Where pretrained bases are cached (a folder, or a prefix in object storage)."""
    return location(cfg.base_dir) if cfg.base_dir else cfg.storage / "base"


def ensure_base(
    cfg: RunConfig, progress: bool = False, log: Callable[[str], object] = print
) -> Path | None:
    """The student's pretrained base, built and cached on first need (None: no base: `--base
    scratch`, or a student that starts from the user's `--student-weights`)."""
    own = STUDENTS.trait(cfg.student, "takes_weights", False) and cfg.student_weights
    if cfg.base != "pretrained" or own:
        return None
    if cfg.student not in BASES:
        raise ValueError(
            f"student {cfg.student!r} has no pretraining recipe in BASES: run it with --base "
            "scratch, or give it --student-weights"
        )
    return ensure_pretrained(base_dir(cfg), base_spec(cfg), progress, log, BASES[cfg.student])


def make_student(cfg: RunConfig, cls: type[Student] | None = None) -> Student:
    """The base student every method starts from (and cumulative restarts from each night)."""
    return (cls or STUDENTS[cfg.student]).from_config(cfg, ensure_base(cfg))


def checkpoint_path(cfg: RunConfig, day: int) -> StoragePath:
    """Where the student trained on the night after `day` is stored (per robot and run)."""
    return cfg.storage / "checkpoints" / cfg.robot_id / cfg.run_id / f"day-{day}.pt"


def load_student(cfg: RunConfig, day: int, cls: type[Student] | None = None) -> Student:
    """The student trained after `day` (the base student for day 0)."""
    if day <= 0:
        return make_student(cfg, cls)
    path = checkpoint_path(cfg, day)
    if not path.exists():
        raise MissingCheckpoint(
            f"no student checkpoint for run {cfg.run_id} day {day} at {path}: run day {day} first"
        )
    try:
        with local_copy(path) as local:
            student = (cls or STUDENTS[cfg.student]).load(
                local, image_size=cfg.image_size, device=cfg.yolo.device
            )
    except Exception as e:  # torch's errors never name the file
        raise CheckpointError(
            f"the student checkpoint of run {cfg.run_id} day {day} at {path} does not load "
            f"({type(e).__name__}: {str(e)[:200]}); delete it and run day {day} again"
        ) from None
    follow = getattr(student, "follow_run", None)
    if follow is not None:  # tonight's fit follows the run's settings, not an older file's
        follow(cfg)
    return student


class MissingCheckpoint(UsageError, FileNotFoundError):
    """No student checkpoint for a day that has not been run."""


class CheckpointError(ClearError, RuntimeError):
    """A student checkpoint that exists but does not load (truncated, damaged)."""


def save_student(student: Student, path: StoragePath) -> None:
    """Save atomically: a crash never leaves a half-written checkpoint (one upload on S3)."""
    tmp = scratch_file(path, ".partial.pt")
    try:
        with space_checked(path):
            student.save(tmp)
            upload_file(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
