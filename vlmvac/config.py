"""Run configuration: one dataclass whose defaults are the paper's protocol, scaled to a CPU.

Each field carries its help and its checks in `metadata` (`help`, and `ge`/`gt`/`le` bounds or
`choices`; `results=False` for a field that never changes a run's results, which a finished run
may change); the CLI is generated from them. A leaf: backend names (method, teacher, grounder,
embedder, student, image features, label check, world, source) are checked against the
registries, and the grounder left to the teacher is filled in, by
`vlmvac.pipeline.backends.check` (`resolve`, then `validate`), where configs are made.
"""

from __future__ import annotations

import os
import re
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from vlmvac.endpoints import url_problem
from vlmvac.errors import UsageError
from vlmvac.fieldcheck import INT64_MAX, ConfigError, check_field
from vlmvac.printable import escape_controls
from vlmvac.storage import StoragePath, location

PAPER_METHODS = ("replay", "naive", "cumulative")
OOD_GATES = ("familiarity", "none")
BASES = ("pretrained", "scratch")
# vlmvac.student.yolo_recipe.RECIPES' names (a test holds them equal; config loads no torch)
YOLO_RECIPES = ("ultralytics", "nightly", "nightly-frozen")
DEVICES = ("cpu", "cuda")
# How the VLM grounder reads a box's numbers (vlmvac.teacher.boxes.BOX_FORMATS says each).
GROUNDER_BOX_FORMATS = ("auto", "pixels", "0-1000", "0-1", "resized")
GROUNDER_BOX_FORMATS += ("qwen2-vl", "qwen2.5-vl", "gemini", "florence-2", "gpt-4o")
DEFAULT_WORLD = "paper"  # its runs carry no world in their names
DEFAULT_ROBOT = "robot-0"  # a single robot's runs, and the first robot of a fleet
RUN_ID_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")  # safe as one directory name
SECRET_NAME_RE = re.compile(r"[a-z0-9-]*")  # what Prefect takes as a block's name ("": none)
# Ceilings of the numeric fields, past any real run, each said in its option's --help.
MAX_DAYS = 10_000  # 27 years of nights
MAX_FRAMES = 100_000  # frames of one day (or of a buffer): far past the paper's 270
MAX_EPOCHS = 1_000  # the paper trains 100 a night
HOUR, WEEK = 3600.0, 7 * 24 * 3600.0
# The simulated teacher's error scale: the largest rate of every profile (0.3) times this stays
# a probability; past it rates clip at 1 and every answer errs the same way.
MAX_ERROR_SCALE = 3.0


def check_run_id(run_id: str) -> str:
    """`run_id` if it is safe as a directory name (letters, digits, . _ -), else UsageError."""
    if not isinstance(run_id, str) or not RUN_ID_RE.fullmatch(run_id):
        raise UsageError(f"bad run_id {run_id!r}: use letters, digits, '.', '_' or '-' (not first)")
    return run_id


def default_storage() -> StoragePath:
    """`$VLMVAC_STORAGE`, else `./storage` (a local Path, or a RemotePath for s3://...)."""
    return location(os.environ.get("VLMVAC_STORAGE") or "storage")  # set but empty: unset


def _opt(default: Any, help: str, **checks: Any) -> Any:
    """A field with its help and checks (`ge`, `gt`, `le`, `choices`) in its metadata."""
    if callable(default):
        return field(default_factory=default, metadata={"help": help, **checks})
    return field(default=default, metadata={"help": help, **checks})


@dataclass
class RunConfig:
    """Everything that determines one run (one method, one seed) of the operating-day loop."""

    method: str = _opt(
        "replay",
        "replay strategy: replay (language k-means replay, the paper), naive (today only, warm), "
        "cumulative (everything, from the base), random (uniform draw, same buffer size), "
        "balanced (equal per teacher-named item and floor), vision-replay (k-means on image "
        "features); candidates to beat random (docs/results.md): replay-sqrt (cluster shares by "
        "the square root of their size), replay-strata (shares by size, at least 5 each), "
        "replay-rainbow (each cluster spread over the student's uncertainty)",
    )
    seed: int = _opt(0, "world and model seed", ge=0, le=INT64_MAX)
    days: int = _opt(9, "virtual days to run", ge=1, le=MAX_DAYS, results=False)
    # frames
    source: str = _opt(
        "world",
        "frame source: world (the synthetic household), folder:PATH (image files; subfolders "
        "are days in name order), video:PATH[@K] (every K-th frame), rosbag:PATH[#TOPIC][@K] "
        "(a ROS 2/ROS 1 bag camera topic; a folder of bags is one day per bag)",
    )
    world: str = _opt(
        DEFAULT_WORLD,
        "synthetic world: paper (the paper's 3 rooms, 9-day cycle) or large (12 floors, 33 "
        "categories, rooms recurring irregularly over 30 days with long gaps; runs are named "
        "large-METHOD-sSEED)",
    )
    frames_per_day: int = _opt(
        270,
        "frames per virtual day of the synthetic world (the paper: about 270); folder, video "
        "and rosbag sources give every frame a day holds (video and rosbag: every K-th, @K)",
        ge=1,
        le=MAX_FRAMES,
    )
    image_size: int = _opt(
        128, "frame side in pixels for the synthetic world and the student", ge=16, le=2048
    )
    # gate
    gate_threshold: float = _opt(
        0.9,
        "a frame goes to the teacher when no student box reaches this confidence",
        ge=0.0,
        le=1.0,
    )
    # The gate may also ask about frames unlike the student's training frames (the paper's
    # future work, our one documented deviation); it never changes a detection or a metric.
    ood_gate: str = _opt(
        "familiarity",
        "familiarity: the gate also asks about frames unlike the student's training frames "
        "(confidence x familiarity; our one documented deviation from the paper, which never "
        "enters a metric); none: the paper's confidence-only gate",
        choices=OOD_GATES,
    )
    # teacher
    teacher: str = _opt(
        "simulated",
        "teacher backend: simulated (offline, answers from the world's truth) or openai (any "
        "OpenAI-compatible chat endpoint: GPT-4o, vLLM, Ollama, LM Studio; key from "
        "OPENAI_API_KEY)",
    )
    teacher_model: str = _opt("gpt-4o", "model name sent to the OpenAI-compatible endpoint")
    teacher_base_url: str | None = _opt(
        None, "OpenAI-compatible endpoint, e.g. http://localhost:11434/v1 (default: OpenAI)"
    )
    # 20 s is 4x or more a GPT-4o one-image answer; with two tries a frame and the breaker at 5
    # of 4 in flight, a dead teacher fails a day in two waves of 2 x 20 + 1 s (README).
    teacher_timeout_s: float = _opt(
        20.0,
        "deadline on each request to the VLM teacher, connect plus every byte of the reply "
        "(seconds); one frame's tries and waits together end within 2 x this + 5",
        gt=0.0,
        le=HOUR,
        results=False,
    )
    teacher_api_key_secret: str | None = _opt(
        None, "name of a Prefect Secret block holding the API key (for deployments)", results=False
    )
    teacher_error_rate: float = _opt(
        0.03, "simulated teacher: fraction of wrong answers", ge=0.0, le=0.8
    )
    teacher_profile: str = _opt(
        "default",
        "simulated teacher's error model (docs/teacher.md): default (misses, loose boxes, "
        "false positives, look-alikes, free-form names, miscounts, hallucinations, at cited or "
        "conservative rates, half of them systematic per item and floor), paper (default's "
        "grounding, naming errors scaled to the paper's measured 93% cluster purity with "
        "GPT-4o) or oracle (answers from the truth with only --teacher-error-rate's mistakes, "
        "an ablation)",
        choices=("default", "paper", "oracle"),
    )
    teacher_error_scale: float = _opt(
        1.0,
        "simulated teacher: every rate of --teacher-profile times this (0: the oracle's answers)",
        ge=0.0,
        le=MAX_ERROR_SCALE,
    )
    teacher_concurrency: int = _opt(
        4, "teacher requests in flight at once", ge=1, le=256, results=False
    )
    teacher_fleet_limit: int = _opt(
        0,
        "under Prefect, teacher requests in flight at once across every run of the fleet: each "
        "request holds a slot of the global concurrency limit vlmvac-teacher (created with this "
        "many slots when missing; `vlmvac deploy` sets it; `prefect gcl update` changes it) "
        "(default: 0, no fleet limit)",
        ge=0,
        le=10_000,
        results=False,
    )
    query_timeout_s: float | None = _opt(
        None,
        "under Prefect, the query-teacher step fails after this many seconds (default: no limit)",
        gt=0.0,
        le=WEEK,
        results=False,
    )
    max_teacher_failures: float = _opt(
        0.5,
        "the day fails (not done, exit 1) when more of its teacher requests fail than this: a "
        "share below 1 or a count from 1; fewer failures leave the day not done too, so a "
        "re-run asks them again",
        ge=0.0,
        le=1_000_000,
        results=False,
    )
    teacher_breaker: int = _opt(
        5,
        "consecutive refused, unreachable, garbage, timed-out, rate-limited or 5xx teacher "
        "requests (each after its retries) after which "
        "the day stops asking and fails (0: never)",
        ge=0,
        le=10_000,
        results=False,
    )
    max_queries_per_day: int | None = _opt(
        None,
        "teacher budget per day; uncertain frames beyond it are recorded as deferred",
        ge=0,
        le=MAX_FRAMES,
    )
    # Confident frames also asked, only to score the student against the teacher (never trained
    # on); None: all of them with the free simulated teacher, 5% with a real one.
    audit_fraction: float | None = _opt(
        None,
        "share of confident frames also asked, only to score the student against the teacher, "
        "never trained on (default: all with the simulated teacher, 5% with a real one)",
        ge=0.0,
        le=1.0,
    )
    grounder: str | None = _opt(
        None,
        "grounding backend: simulated (the world's truth), vlm (the teacher's own model asked "
        "for boxes, at --teacher-base-url), owlvit or owlv2 (local weights only) (default: the "
        "teacher's own: simulated for the simulated teacher, vlm for openai)",
    )
    grounder_model: str | None = _opt(
        None, "local folder (or HF cache id) of the OWL-ViT/OWLv2 weights"
    )
    grounder_box_format: str = _opt(
        "auto",
        "how the VLM grounder reads the numbers of a box (docs/real-teachers.md): pixels (of the "
        "frame sent), 0-1000, 0-1, resized (pixels of the model's resized input), a model "
        "family's own (qwen2-vl, qwen2.5-vl, gemini, florence-2, gpt-4o), or auto: the family "
        "--teacher-model's name names, else only what the answer settles itself (an answer "
        "that reads as different boxes in pixels and 0-1000 gets no box, no_box, and the run "
        "one warning)",
        choices=GROUNDER_BOX_FORMATS,
    )
    grounding_threshold: float = _opt(
        0.1,
        "the label rule, for every grounder: an avoid label keeps the grounded boxes scored at "
        "or above this, best first, at most the answer's count; none left: no_box, never trained "
        "on (0.1: OWL-ViT's own detection threshold; the VLM grounder's boxes score 1)",
        ge=0.0,
        le=1.0,
    )
    # learning from an erring teacher
    label_check: str = _opt(
        "none",
        "which stored answers the buffer may train on (docs/teacher.md): none (every one, the "
        "paper), agreement (hold out answers the gating student contradicts at "
        "--label-check-conf) or cleanlab (hold out answers whose cleanlab object-detection label "
        "quality score from the gating student's predictions is 0.1 or less; the clean extra)",
    )
    label_check_conf: float = _opt(
        0.5,
        "--label-check agreement: the student's confidence at which its box contradicts a label",
        ge=0.0,
        le=1.0,
    )
    calibration: str = _opt(
        "anchored",
        "built-in student: what its confidences are calibrated to (docs/teacher.md): anchored "
        "(through the labels' noise, estimated where the student is surest, so 0.9 means 90% "
        "right) or labels (the teacher's labels as they are, so 0.9 means 90% of them agree)",
        choices=("labels", "anchored"),
    )
    # replay
    embedder: str = _opt(
        "minilm",
        "answer embeddings: minilm (all-MiniLM-L6-v2, bundled), tfidf (model-free) or openai "
        "(OpenAI embeddings via --teacher-base-url's endpoint, cached)",
    )
    embedder_model: str = _opt(
        "text-embedding-3-small",
        "model for --embedder openai (text-embedding-3-small, text-embedding-ada-002)",
    )
    image_features: str = _opt(
        "colour", "image features that vision-replay clusters: colour, student"
    )
    buffer_size: int = _opt(
        300, "replay buffer size (frames trained each night)", ge=1, le=MAX_FRAMES
    )
    n_clusters: int = _opt(20, "k-means clusters for language replay", ge=1, le=10_000)
    # student
    student: str = _opt(
        "builtin",
        "student detector: builtin (compact torch detector, CPU-friendly) or yolov8n "
        "(ultralytics, pip install -e .[yolo])",
    )
    student_weights: str | None = _opt(
        None,
        "YOLOv8n weights (.pt, e.g. COCO yolov8n.pt) to start from, with a new 2-class head; "
        "without, the --base (pretrained here, or yolov8n.yaml from random init)",
    )
    yolo_recipe: str = _opt(
        "ultralytics",
        "how yolov8n trains each night: ultralytics (its own defaults, made for 100+ epochs on "
        "COCO), nightly (no warm-up, a step per batch, no mosaic) or nightly-frozen (the same "
        "with the backbone frozen); docs/results.md has the study that picks one",
        choices=YOLO_RECIPES,
    )
    # Every method starts from the base; "pretrained" is the built-in student's analogue of
    # COCO weights (`vlmvac pretrain`), "scratch" a random init (an ablation).
    base: str = _opt(
        "pretrained",
        "the base every method starts from (and cumulative restarts from): pretrained (the "
        "student, built-in or yolov8n, pretrained on other floors and objects with a fresh "
        "2-class head, as COCO weights are for the paper's YOLOv8n; built once and cached; "
        "--student-weights replaces it) or scratch (random init, an ablation)",
        choices=BASES,
    )
    pretrain_frames: int = _opt(
        1500, "frames of the pretraining world for the student's base", ge=1, le=MAX_FRAMES
    )
    pretrain_epochs: int = _opt(
        12, "epochs of pretraining for the student's base", ge=1, le=MAX_EPOCHS
    )
    base_dir: str | None = _opt(
        None, "folder where pretrained bases are cached (default: STORAGE/base)", results=False
    )
    device: str = _opt("cpu", "torch device for YOLOv8n (cpu or cuda)", choices=DEVICES)
    # The same epochs for every method each night (the paper: 100 on a GPU).
    epochs: int = _opt(
        30,
        "training epochs per night, the same for every method (the paper: 100 on a GPU)",
        ge=0,
        le=MAX_EPOCHS,
    )
    holdout_frames: int = _opt(
        60,
        "held-out frames per room seen so far, scored after each night (forgetting); 0: off",
        ge=0,
        le=10_000,
    )
    # A wall-clock cap per night breaks comparability between methods: off unless asked for.
    max_train_seconds: float | None = _opt(
        None,
        "cap on training time per night (seconds); off by default because a wall-clock cap "
        "gives methods unequal budgets and breaks comparability",
        gt=0.0,
        le=WEEK,
    )
    fine_tune_timeout_s: float | None = _opt(
        None,
        "under Prefect, the fine-tune step fails after this many seconds (default: no limit); "
        "unlike --max-train-seconds it never shortens training, it fails the day",
        gt=0.0,
        le=WEEK,
        results=False,
    )
    energy_idle_s: float = _opt(
        10.0,
        "with NVML, idle GPU power is averaged over this long before each night's training "
        "and subtracted (the paper's protocol)",
        ge=0.0,
        le=HOUR,
        results=False,
    )
    threads: int = _opt(0, "torch CPU threads (0: up to 2)", ge=0, le=1024, results=False)
    storage: StoragePath = _opt(
        default_storage,
        "data root: a folder, file://PATH or s3://BUCKET/PREFIX; Parquet pool, images, "
        "checkpoints, caches (default: $VLMVAC_STORAGE or ./storage)",
        results=False,
    )
    run_id: str = _opt(
        "", "the run's name (default: METHOD-sSEED, ROBOT-METHOD-sSEED past robot-0)", results=False
    )
    robot_id: str = _opt(
        DEFAULT_ROBOT,
        "the robot this run belongs to: its own home in the synthetic world (robot-0's is the "
        "paper's) and its own partitions in every table",
    )

    def __post_init__(self) -> None:
        self.storage = location(self.storage)
        if not self.run_id:
            self.run_id = f"{self.method}-s{self.seed}"
            if self.world != DEFAULT_WORLD:  # never the same run as the default world's
                self.run_id = f"{self.world}-{self.run_id}"
            if self.robot_id != DEFAULT_ROBOT:  # run ids stay unique across a fleet
                self.run_id = f"{self.robot_id}-{self.run_id}"
        for f in fields(self):
            check_field(f.name, getattr(self, f.name), f.metadata)
        if self.teacher_base_url is not None:
            why = url_problem(self.teacher_base_url)
            if why:
                raise ConfigError("teacher_base_url", why)
        for name in ("run_id", "robot_id"):
            try:
                check_run_id(getattr(self, name))
            except ValueError as e:
                raise ConfigError(name, str(e).replace("run_id", name)) from None
        secret = self.teacher_api_key_secret
        if secret is not None and not SECRET_NAME_RE.fullmatch(secret):
            raise ConfigError(
                "teacher_api_key_secret",
                f"bad Secret block name '{escape_controls(secret)}': Prefect's block names hold "
                "lowercase letters, digits and '-' only",
            )

    def result_changes(self, stored: dict) -> list[str]:
        """The fields that change results whose value differs from the stored config `stored`."""
        mine = self.to_dict()
        return [
            f.name
            for f in fields(self)
            if f.metadata.get("results", True)
            and f.name in stored
            and stored[f.name] != mine[f.name]
        ]

    def to_dict(self) -> dict:
        """A JSON-friendly dict (paths as strings)."""
        d = asdict(self)
        d["storage"] = str(self.storage)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> RunConfig:
        """The inverse of `to_dict`, ignoring unknown keys."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})
