"""Run configuration: one dataclass whose defaults are the paper's protocol, scaled to a CPU."""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

METHODS = ("replay", "naive", "cumulative", "random", "balanced", "vision-replay")
PAPER_METHODS = ("replay", "naive", "cumulative")
OOD_GATES = ("familiarity", "none")
BASES = ("pretrained", "scratch")
DEVICES = ("cpu", "cuda")


def default_storage() -> Path:
    """`$VLMVAC_STORAGE`, else `./storage`."""
    return Path(os.environ.get("VLMVAC_STORAGE", "storage"))


@dataclass
class RunConfig:
    """Everything that determines one run (one method, one seed) of the operating-day loop."""

    method: str = "replay"
    seed: int = 0
    days: int = 9
    # frames
    source: str = "world"
    frames_per_day: int = 270
    image_size: int = 128
    # gate
    gate_threshold: float = 0.9
    # The gate may also ask about frames unlike the student's training frames (the paper's
    # future work, our one documented deviation); it never changes a detection or a metric.
    ood_gate: str = "familiarity"
    # teacher
    teacher: str = "simulated"
    teacher_model: str = "gpt-4o"
    teacher_base_url: str | None = None
    teacher_timeout_s: float = 30.0
    teacher_api_key_secret: str | None = None  # name of a Prefect Secret block holding the key
    teacher_error_rate: float = 0.03
    teacher_concurrency: int = 4
    max_queries_per_day: int | None = None
    # Confident frames also asked, only to score the student against the teacher (never trained
    # on); None: all of them with the free simulated teacher, 5% with a real one.
    audit_fraction: float | None = None
    grounder: str = "simulated"
    grounder_model: str | None = None
    # replay
    embedder: str = "minilm"
    embedder_model: str = "text-embedding-3-small"  # for embedder "openai"
    image_features: str = "colour"  # what vision-replay clusters
    buffer_size: int = 300
    n_clusters: int = 20
    # student
    student: str = "builtin"  # or "yolov8n" (pip install -e .[yolo])
    student_weights: str | None = None  # YOLOv8n .pt to start from; none: yolov8n.yaml, random init
    # Every method starts from the base; "pretrained" is the built-in student's analogue of
    # COCO weights (`vlmvac pretrain`), "scratch" a random init (an ablation).
    base: str = "pretrained"
    pretrain_frames: int = 1500
    pretrain_epochs: int = 12
    base_dir: str | None = None  # where bases are cached; None: STORAGE/base
    device: str = "cpu"
    # The same epochs for every method each night (the paper: 100 on a GPU).
    epochs: int = 30
    holdout_frames: int = 60  # per room seen so far, scored after each night (forgetting); 0: off
    # A wall-clock cap per night breaks comparability between methods: off unless asked for.
    max_train_seconds: float | None = None
    energy_idle_s: float = 10.0  # NVML: idle power averaged over this long before training
    threads: int = 0  # 0: torch's choice capped at 2
    storage: Path = field(default_factory=default_storage)
    run_id: str = ""

    def __post_init__(self) -> None:
        for name, choices in (
            ("method", METHODS),
            ("ood_gate", OOD_GATES),
            ("base", BASES),
            ("device", DEVICES),
        ):
            if getattr(self, name) not in choices:
                raise ValueError(
                    f"unknown {name} {getattr(self, name)!r}; choose from {', '.join(choices)}"
                )
        if self.device == "cuda" and self.student == "builtin":
            raise ValueError("the built-in student runs on the CPU; --device cuda is for yolov8n")
        self.storage = Path(self.storage)
        if not self.run_id:
            self.run_id = f"{self.method}-s{self.seed}"

    @property
    def audit(self) -> float:
        """The audit fraction in force (see `audit_fraction`)."""
        if self.audit_fraction is not None:
            return self.audit_fraction
        return 1.0 if self.teacher == "simulated" else 0.05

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
