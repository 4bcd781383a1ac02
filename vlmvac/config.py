"""Run configuration: one dataclass whose defaults are the paper's protocol, scaled to a CPU.

Each field carries its help and its checks in `metadata` (`help`, and `ge`/`gt`/`le` bounds or
`choices`; `results=False` for a field that never changes a run's results, which a finished run
may change); the CLI is generated from them. A backend's own settings sit in a nested group
(`vlmvac.settings`: `cfg.simulated.profile`), each field still one option by its flat name
(`--teacher-profile`, `teacher_profile` in `to_dict`), so flags and stored configs read as
before. A leaf: backend names (method, teacher, grounder,
embedder, student, image features, label check, world, source) are checked against the
registries, and the grounder left to the teacher is filled in, by
`vlmvac.pipeline.backends.check` (`resolve`, then `validate`), where configs are made.
"""

from __future__ import annotations

import os
import re
import typing
from dataclasses import Field, dataclass, fields
from functools import cache
from typing import Any

from vlmvac.errors import UsageError
from vlmvac.fieldcheck import INT64_MAX, ConfigError, check_field
from vlmvac.settings import (
    HOUR,
    WEEK,
    EmbedderSettings,
    EndpointSettings,
    GrounderSettings,
    Settings,
    SimulatedSettings,
    YoloSettings,
    group,
    opt,
)
from vlmvac.storage import StoragePath, location

PAPER_METHODS = ("replay", "naive", "cumulative")
OOD_GATES = ("familiarity", "none")
BASES = ("pretrained", "scratch")
DEFAULT_WORLD = "paper"  # its runs carry no world in their names
DEFAULT_ROBOT = "robot-0"  # a single robot's runs, and the first robot of a fleet
RUN_ID_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")  # safe as one directory name
# Ceilings of the numeric fields, past any real run, each said in its option's --help.
MAX_DAYS = 10_000  # 27 years of nights
MAX_FRAMES = 100_000  # frames of one day (or of a buffer): far past the paper's 270
MAX_EPOCHS = 1_000  # the paper trains 100 a night


def check_run_id(run_id: str) -> str:
    """`run_id` if it is safe as a directory name (letters, digits, . _ -), else UsageError."""
    if not isinstance(run_id, str) or not RUN_ID_RE.fullmatch(run_id):
        raise UsageError(f"bad run_id {run_id!r}: use letters, digits, '.', '_' or '-' (not first)")
    return run_id


def default_storage() -> StoragePath:
    """`$VLMVAC_STORAGE`, else `./storage` (a local Path, or a RemotePath for s3://...)."""
    return location(os.environ.get("VLMVAC_STORAGE") or "storage")  # set but empty: unset


@dataclass
class RunConfig:
    """Everything that determines one run (one method, one seed) of the operating-day loop."""

    method: str = opt(
        "replay",
        "replay strategy: replay (language k-means replay, the paper), naive (today only, warm), "
        "cumulative (everything, from the base), random (uniform draw, same buffer size), "
        "balanced (equal per teacher-named item and floor), vision-replay (k-means on image "
        "features); candidates to beat random (docs/results.md): replay-sqrt (cluster shares by "
        "the square root of their size), replay-strata (shares by size, at least 5 each), "
        "replay-rainbow (each cluster spread over the student's uncertainty), replay-reservoir "
        "(each cluster's frames with the smallest fixed random keys, so picks keep their place), "
        "replay-auto (the number of clusters by silhouette) and replay-rare (shares by size, a "
        "cluster seen on at most 2 days the equal share)",
    )
    seed: int = opt(0, "world and model seed", ge=0, le=INT64_MAX)
    days: int = opt(9, "virtual days to run", ge=1, le=MAX_DAYS, results=False)
    # frames
    source: str = opt(
        "world",
        "frame source: world (the synthetic household), folder:PATH (image files; subfolders "
        "are days in name order), video:PATH[@K] (every K-th frame), rosbag:PATH[#TOPIC][@K] "
        "(a ROS 2/ROS 1 bag camera topic; a folder of bags is one day per bag)",
    )
    world: str = opt(
        DEFAULT_WORLD,
        "synthetic world: paper (the paper's 3 rooms, 9-day cycle) or large (12 floors, 33 "
        "categories, rooms recurring irregularly over 30 days with long gaps; runs are named "
        "large-METHOD-sSEED)",
    )
    frames_per_day: int = opt(
        270,
        "frames per virtual day of the synthetic world (the paper: about 270); folder, video "
        "and rosbag sources give every frame a day holds (video and rosbag: every K-th, @K)",
        ge=1,
        le=MAX_FRAMES,
    )
    image_size: int = opt(
        128, "frame side in pixels for the synthetic world and the student", ge=16, le=2048
    )
    # gate
    gate_threshold: float = opt(
        0.9,
        "a frame goes to the teacher when no student box reaches this confidence",
        ge=0.0,
        le=1.0,
    )
    # The gate may also ask about frames unlike the student's training frames (the paper's
    # future work, our one documented deviation); it never changes a detection or a metric.
    ood_gate: str = opt(
        "familiarity",
        "familiarity: the gate also asks about frames unlike the student's training frames "
        "(confidence x familiarity; our one documented deviation from the paper, which never "
        "enters a metric); none: the paper's confidence-only gate",
        choices=OOD_GATES,
    )
    # teacher
    teacher: str = opt(
        "simulated",
        "teacher backend: simulated (offline, answers from the world's truth) or openai (any "
        "OpenAI-compatible chat endpoint: GPT-4o, vLLM, Ollama, LM Studio; key from "
        "OPENAI_API_KEY)",
    )
    endpoint: EndpointSettings = group(EndpointSettings, "the OpenAI-compatible endpoint")
    simulated: SimulatedSettings = group(SimulatedSettings, "the simulated teacher")
    teacher_concurrency: int = opt(
        4, "teacher requests in flight at once", ge=1, le=256, results=False
    )
    teacher_fleet_limit: int = opt(
        0,
        "under Prefect, teacher requests in flight at once across every run of the fleet: each "
        "request holds a slot of the global concurrency limit vlmvac-teacher (created with this "
        "many slots when missing; `vlmvac deploy` sets it; `prefect gcl update` changes it) "
        "(default: 0, no fleet limit)",
        ge=0,
        le=10_000,
        results=False,
    )
    query_timeout_s: float | None = opt(
        None,
        "under Prefect, the query-teacher step fails after this many seconds (default: no limit)",
        gt=0.0,
        le=WEEK,
        results=False,
    )
    max_teacher_failures: float = opt(
        0.5,
        "the day fails (not done, exit 1) when more of its teacher requests fail than this: a "
        "share below 1 or a count from 1; fewer failures leave the day not done too, so a "
        "re-run asks them again",
        ge=0.0,
        le=1_000_000,
        results=False,
    )
    teacher_breaker: int = opt(
        5,
        "consecutive refused, unreachable, garbage, timed-out, rate-limited or 5xx teacher "
        "requests (each after its retries) after which "
        "the day stops asking and fails (0: never)",
        ge=0,
        le=10_000,
        results=False,
    )
    max_queries_per_day: int | None = opt(
        None,
        "teacher budget per day; uncertain frames beyond it are recorded as deferred",
        ge=0,
        le=MAX_FRAMES,
    )
    # Confident frames also asked, only to score the student against the teacher (never trained
    # on); None: all of them with the free simulated teacher, 5% with a real one.
    audit_fraction: float | None = opt(
        None,
        "share of confident frames also asked, only to score the student against the teacher, "
        "never trained on (default: all with the simulated teacher, 5% with a real one)",
        ge=0.0,
        le=1.0,
    )
    grounder: str | None = opt(
        None,
        "grounding backend: simulated (the world's truth), vlm (the teacher's own model asked "
        "for boxes, at --teacher-base-url), owlvit or owlv2 (local weights only) (default: the "
        "teacher's own: simulated for the simulated teacher, vlm for openai)",
    )
    grounding: GrounderSettings = group(GrounderSettings, "the grounders")
    grounding_threshold: float = opt(
        0.1,
        "the label rule, for every grounder: an avoid label keeps the grounded boxes scored at "
        "or above this, best first, at most the answer's count; none left: no_box, never trained "
        "on (0.1: OWL-ViT's own detection threshold; the VLM grounder's boxes score 1)",
        ge=0.0,
        le=1.0,
    )
    # learning from an erring teacher
    label_check: str = opt(
        "none",
        "which stored answers the buffer may train on (docs/teacher.md): none (every one, the "
        "paper), agreement (hold out answers the gating student contradicts at "
        "--label-check-conf) or cleanlab (hold out answers whose cleanlab object-detection label "
        "quality score from the gating student's predictions is 0.1 or less; the clean extra)",
    )
    label_check_conf: float = opt(
        0.5,
        "--label-check agreement: the student's confidence at which its box contradicts a label",
        ge=0.0,
        le=1.0,
    )
    calibration: str = opt(
        "anchored",
        "the student (built-in or yolov8n): what its confidences are calibrated to "
        "(docs/teacher.md): anchored "
        "(through the labels' noise, estimated where the student is surest, so 0.9 means 90% "
        "right) or labels (the teacher's labels as they are, so 0.9 means 90% of them agree)",
        choices=("labels", "anchored"),
    )
    # replay
    embedder: str = opt(
        "minilm",
        "answer embeddings: minilm (all-MiniLM-L6-v2, bundled), tfidf (model-free) or openai "
        "(OpenAI embeddings via --teacher-base-url's endpoint, cached)",
    )
    embedding: EmbedderSettings = group(EmbedderSettings, "the embedders")
    image_features: str = opt(
        "colour", "image features that vision-replay clusters: colour, student"
    )
    buffer_size: int = opt(
        300, "replay buffer size (frames trained each night)", ge=1, le=MAX_FRAMES
    )
    n_clusters: int = opt(20, "k-means clusters for language replay", ge=1, le=10_000)
    # student
    student: str = opt(
        "builtin",
        "student detector: builtin (compact torch detector, CPU-friendly) or yolov8n "
        "(ultralytics, pip install -e .[yolo])",
    )
    student_weights: str | None = opt(
        None,
        "YOLOv8n weights (.pt, e.g. COCO yolov8n.pt) to start from, with a new 2-class head; "
        "without, the --base (pretrained here, or yolov8n.yaml from random init)",
    )
    yolo: YoloSettings = group(YoloSettings, "the YOLOv8n student")
    # Every method starts from the base; "pretrained" is the built-in student's analogue of
    # COCO weights (`vlmvac pretrain`), "scratch" a random init (an ablation).
    base: str = opt(
        "pretrained",
        "the base every method starts from (and cumulative restarts from): pretrained (the "
        "student, built-in or yolov8n, pretrained on other floors and objects with a fresh "
        "2-class head, as COCO weights are for the paper's YOLOv8n; built once and cached; "
        "--student-weights replaces it) or scratch (random init, an ablation)",
        choices=BASES,
    )
    pretrain_frames: int = opt(
        1500, "frames of the pretraining world for the student's base", ge=1, le=MAX_FRAMES
    )
    pretrain_epochs: int = opt(
        12, "epochs of pretraining for the student's base", ge=1, le=MAX_EPOCHS
    )
    base_dir: str | None = opt(
        None, "folder where pretrained bases are cached (default: STORAGE/base)", results=False
    )
    # The same epochs for every method each night (the paper: 100 on a GPU).
    epochs: int = opt(
        30,
        "training epochs per night, the same for every method (the paper: 100 on a GPU)",
        ge=0,
        le=MAX_EPOCHS,
    )
    holdout_frames: int = opt(
        60,
        "held-out frames per room seen so far, scored after each night (forgetting); 0: off",
        ge=0,
        le=10_000,
    )
    # A wall-clock cap per night breaks comparability between methods: off unless asked for.
    max_train_seconds: float | None = opt(
        None,
        "cap on training time per night (seconds); off by default because a wall-clock cap "
        "gives methods unequal budgets and breaks comparability",
        gt=0.0,
        le=WEEK,
    )
    fine_tune_timeout_s: float | None = opt(
        None,
        "under Prefect, the fine-tune step fails after this many seconds (default: no limit); "
        "unlike --max-train-seconds it never shortens training, it fails the day",
        gt=0.0,
        le=WEEK,
        results=False,
    )
    energy_idle_s: float = opt(
        10.0,
        "with NVML, idle GPU power is averaged over this long before each night's training "
        "and subtracted (the paper's protocol)",
        ge=0.0,
        le=HOUR,
        results=False,
    )
    threads: int = opt(0, "torch CPU threads (0: up to 2)", ge=0, le=1024, results=False)
    storage: StoragePath = opt(
        default_storage,
        "data root: a folder, file://PATH or s3://BUCKET/PREFIX; Parquet pool, images, "
        "checkpoints, caches (default: $VLMVAC_STORAGE or ./storage)",
        results=False,
    )
    run_id: str = opt(
        "", "the run's name (default: METHOD-sSEED, ROBOT-METHOD-sSEED past robot-0)", results=False
    )
    robot_id: str = opt(
        DEFAULT_ROBOT,
        "the robot this run belongs to: its own home in the synthetic world (robot-0's is the "
        "paper's) and its own partitions in every table",
    )

    def __post_init__(self) -> None:
        self.storage = location(self.storage)
        for f in fields(self):
            kind = f.metadata.get("group")
            if kind is not None and isinstance(getattr(self, f.name), dict):
                setattr(self, f.name, kind(**getattr(self, f.name)))
            if kind is not None and not isinstance(getattr(self, f.name), kind):
                got = type(getattr(self, f.name)).__name__
                raise TypeError(f"RunConfig.{f.name} must be a {kind.__name__}, got a {got}")
        if not self.run_id:
            self.run_id = f"{self.method}-s{self.seed}"
            if self.world != DEFAULT_WORLD:  # never the same run as the default world's
                self.run_id = f"{self.world}-{self.run_id}"
            if self.robot_id != DEFAULT_ROBOT:  # run ids stay unique across a fleet
                self.run_id = f"{self.robot_id}-{self.run_id}"
        for name, (where, f) in run_options().items():
            if where is None:
                check_field(name, getattr(self, name), f.metadata)
        for name in ("run_id", "robot_id"):
            try:
                check_run_id(getattr(self, name))
            except ValueError as e:
                raise ConfigError(name, str(e).replace("run_id", name)) from None

    def option(self, name: str) -> Any:
        """The value of option `name` (`teacher_profile`: `self.simulated.profile`)."""
        where, f = run_options()[name]
        return getattr(self if where is None else getattr(self, where), f.name)

    def result_changes(self, stored: dict) -> list[str]:
        """The options that change results whose value differs from the stored config `stored`."""
        mine = self.to_dict()
        return [
            name
            for name, (_, f) in run_options().items()
            if f.metadata.get("results", True) and name in stored and stored[name] != mine[name]
        ]

    def to_dict(self) -> dict:
        """A flat JSON-friendly dict, one key per option (paths as strings): the form stored
        configs, flow parameters and deployments hold."""
        d = {name: self.option(name) for name in run_options()}
        d["storage"] = str(self.storage)
        return d

    @classmethod
    def from_options(cls, **options: Any) -> RunConfig:
        """A config from options by name (`teacher_profile="oracle"`), as the CLI gives them."""
        unknown = sorted(set(options) - set(run_options()))
        if unknown:
            raise TypeError(f"RunConfig has no option {', '.join(map(repr, unknown))}")
        return cls.from_dict(options)

    @classmethod
    def from_dict(cls, d: dict) -> RunConfig:
        """The inverse of `to_dict`, ignoring unknown keys (a group may also be a nested dict)."""
        top: dict[str, Any] = {}
        groups: dict[str, dict[str, Any]] = {}
        for f in fields(cls):
            if f.metadata.get("group") is not None and isinstance(d.get(f.name), dict):
                groups[f.name] = dict(d[f.name])
        for name, (where, f) in run_options().items():
            if name not in d:
                continue
            if where is None:
                top[name] = d[name]
            else:
                groups.setdefault(where, {})[f.name] = d[name]
        return cls(**top, **groups)


@cache
def run_options() -> dict[str, tuple[str | None, Field]]:
    """Every option of a RunConfig, in field order: its name, its group field (None: a field
    of RunConfig itself) and its dataclass field, whose metadata holds its help and checks."""
    out: dict[str, tuple[str | None, Field]] = {}
    for f in fields(RunConfig):
        kind: type[Settings] | None = f.metadata.get("group")
        if kind is None:
            out[f.name] = (None, f)
            continue
        names = kind.option_names()
        by_name = {g.name: g for g in fields(kind)}
        out.update({option: (f.name, by_name[name]) for option, name in names.items()})
    return out


@cache
def option_hints() -> dict[str, Any]:
    """Each option's type hint, as `typing.get_type_hints` gives it."""
    owners: dict[str | None, dict[str, Any]] = {}  # each class's hints, evaluated once
    hints: dict[str, Any] = {}
    for name, (where, f) in run_options().items():
        if where not in owners:
            owner = RunConfig if where is None else options_group(where)
            owners[where] = typing.get_type_hints(owner)
        hints[name] = owners[where][f.name]
    return hints


def options_group(name: str) -> type[Settings]:
    """The Settings class of RunConfig's group field `name`."""
    return next(f.metadata["group"] for f in fields(RunConfig) if f.name == name)
