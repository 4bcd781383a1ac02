"""The built-in student's pretrained base: what COCO weights are to the paper's YOLOv8n.

The backbone, FPN and heads learn to find and name *other* objects (their own categories) on
*other* floors (`vlmvac.sources.world.pretrain`, disjoint from the evaluation rooms). A run's base
student keeps all of it except the last layer of the avoid heatmap and the suck head, which
start fresh, so on day 1 it is unsure of everything and asks the teacher, as the paper's did.

The result is cached under a content key of everything that determines it, built on first need,
and its one-off cost is reported in `<key>.json` beside the weights, never in any day's energy.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import tempfile
import threading
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from vlmvac.storage import RemotePath, StoragePath, location, space_checked, write_bytes
from vlmvac.student.model import ARCH, STRIDE

# Bump when the pretraining recipe changes: it is part of the cache key. 2: the category head's
# initialisation is seeded too, so a base is the same from its seed in any process.
PRETRAIN_VERSION = 2
_LOCK = threading.Lock()


@dataclass(frozen=True)
class PretrainSpec:
    """Everything that determines a base (with the code versions, it makes the cache key)."""

    image_size: int = 128
    frames: int = 1500
    epochs: int = 12
    seed: int = 0
    lr: float = 2e-3
    batch_size: int = 16
    input_size: int | None = None  # None: the student's default for image_size
    arch: dict = field(default_factory=dict)


@dataclass(frozen=True)
class BaseRecipe:
    """How one student's base is made: its name, file prefix, cache-key fields and builder.

    Registered by student name in `vlmvac.student.BASES`; `build(spec, out, progress)` writes
    the base to `out` and returns its one-off cost (`TrainStats.cost`).
    """

    student: str
    prefix: str
    build: Callable[[PretrainSpec, Path, bool], dict]
    key_fields: Callable[[], dict]


def _build_builtin(spec: PretrainSpec, out: Path, progress: bool) -> dict:
    d = pretrain(spec, progress=progress)
    torch.save(d, out)
    return d["cost"]


BUILTIN_RECIPE = BaseRecipe(
    "builtin",
    "base",
    _build_builtin,
    key_fields=lambda: {
        "recipe": PRETRAIN_VERSION,
        "net": {**ARCH, "widths": list(ARCH["widths"])},
    },
)


def base_key(spec: PretrainSpec, recipe: BaseRecipe = BUILTIN_RECIPE) -> str:
    """A short content key of the spec, the pretraining world's and the recipe's versions."""
    from vlmvac.sources.world.pretrain import PRETRAIN_WORLD_VERSION

    payload = {"spec": asdict(spec), "world": PRETRAIN_WORLD_VERSION, **recipe.key_fields()}
    blob = json.dumps(payload, sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def base_path(
    cache_dir: str | Path | RemotePath, spec: PretrainSpec, recipe: BaseRecipe = BUILTIN_RECIPE
) -> StoragePath:
    """Where the base that `recipe` makes for `spec` lives (or will live) under cache_dir."""
    return location(cache_dir) / f"{recipe.prefix}-{base_key(spec, recipe)}.pt"


class _CategoryHead:
    """A per-cell category classifier on the FPN output, trained at each object's centre cell."""

    def __init__(self, net: torch.nn.Module, n_classes: int, classes: list[np.ndarray]):
        fpn = net.smooth[0].out_channels
        self.conv = torch.nn.Conv2d(fpn, n_classes, 1)
        self.classes = classes
        self.features: torch.Tensor | None = None
        self.hook = net.smooth.register_forward_hook(self._keep)

    def _keep(self, _m, _i, out: torch.Tensor) -> None:
        self.features = out

    def loss(self, idx: np.ndarray, boxes: list[np.ndarray]) -> torch.Tensor:
        """Cross-entropy of each object's category at its centre cell."""
        feats = self.features
        n = feats.shape[-1]
        rows, ys, xs, ys_cls = [], [], [], []
        for b, (i, bx) in enumerate(zip(idx, boxes)):
            for box, c in zip(bx, self.classes[i]):
                rows.append(b)
                xs.append(min(max(int((box[0] + box[2]) / 2 // STRIDE), 0), n - 1))
                ys.append(min(max(int((box[1] + box[3]) / 2 // STRIDE), 0), n - 1))
                ys_cls.append(int(c))
        if not rows:
            return feats.sum() * 0.0
        picked = feats[torch.tensor(rows), :, torch.tensor(ys), torch.tensor(xs)].float()
        return F.cross_entropy(self.conv(picked[:, :, None, None]).flatten(1), torch.tensor(ys_cls))


def pretrain(spec: PretrainSpec, progress: bool = False, threads: int | None = None) -> dict:
    """Train a base from scratch on the pretraining world; returns the file's contents."""
    from vlmvac.metrics.energy import EnergyMeter
    from vlmvac.sources.world.pretrain import PRETRAIN_CATEGORIES, make_pretrain_frames
    from vlmvac.student.builtin import BuiltinStudent
    from vlmvac.student.train import (
        label_targets,
        num_threads,
        resize_images,
        seeded,
        train_loop,
    )

    student = BuiltinStudent(
        spec.image_size,
        seed=spec.seed,
        lr=spec.lr,
        batch_size=spec.batch_size,
        input_size=spec.input_size,
        arch=spec.arch,
    )
    frames = make_pretrain_frames(spec.seed, spec.frames, spec.image_size)
    labels = [f.label() for f in frames]
    arr, scales = resize_images([f.image for f in frames], student.input_size)
    boxes, empty = label_targets(labels, scales)
    with seeded(spec.seed):
        head = _CategoryHead(student.net, len(PRETRAIN_CATEGORIES), [f.classes for f in frames])
    try:
        # No torch RNG draws in training (see BuiltinStudent.fit): nothing to seed or lock.
        with EnergyMeter() as meter, num_threads(threads or student._train_threads()):
            stats = train_loop(
                student.net,
                arr,
                boxes,
                empty,
                spec.epochs,
                seed=spec.seed,
                lr=spec.lr,
                batch_size=spec.batch_size,
                bf16=student.bf16,
                progress=progress,
                pos_radius=student.pos_radius,
                aux=head.loss,
                aux_params=list(head.conv.parameters()),
            )
    finally:
        head.hook.remove()
    return {
        "format": 1,
        "key": base_key(spec),
        "state_dict": {k: v.detach().clone() for k, v in student.net.state_dict().items()},
        "student_options": {
            "input_size": student.input_size,
            "arch": dict(spec.arch),
            "lr": student.lr,
            "batch_size": student.batch_size,
        },
        "cost": stats.cost(spec.frames, meter),
    }


def _ensure_remote_base(
    cache_dir: RemotePath, spec: PretrainSpec, progress: bool, log: Callable, recipe: BaseRecipe
) -> Path:
    """A local copy (in the system temp dir) of the base stored under the remote `cache_dir`;
    built locally and uploaded (with its cost file) when the bucket has none yet."""
    remote = base_path(cache_dir, spec, recipe)
    tag = hashlib.sha256(str(cache_dir).encode()).hexdigest()[:12]
    local_dir = Path(tempfile.gettempdir()) / f"vlmvac-base-{tag}"
    local = base_path(local_dir, spec, recipe)
    if local.exists():
        return local
    local_dir.mkdir(parents=True, exist_ok=True)
    if remote.is_file():
        tmp = local.with_name(f"{local.stem}.{os.getpid()}-{threading.get_ident()}.partial")
        try:
            with space_checked(local):
                remote.fs.get_file(remote.path, str(tmp))
                with contextlib.suppress(FileNotFoundError):
                    write_bytes(
                        local.with_suffix(".json"), remote.with_suffix(".json").read_bytes()
                    )
                tmp.replace(local)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        return local
    ensure_base(local_dir, spec, progress=progress, log=log, recipe=recipe)
    remote.fs.put_file(str(local), remote.path)
    info = local.with_suffix(".json")
    if info.exists():
        remote.with_suffix(".json").write_bytes(info.read_bytes())
    return local


def ensure_base(
    cache_dir: str | Path | RemotePath,
    spec: PretrainSpec,
    progress: bool = False,
    log=print,
    recipe: BaseRecipe = BUILTIN_RECIPE,
) -> Path:
    """The cached base that `recipe` makes for `spec`, pretrained first if missing (one builder
    at a time). A base under an s3:// `cache_dir` is kept there and used through a local copy.
    """
    cache_dir = location(cache_dir)
    if isinstance(cache_dir, RemotePath):
        return _ensure_remote_base(cache_dir, spec, progress, log, recipe)
    path = base_path(cache_dir, spec, recipe)
    if path.exists():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    with _LOCK, open(path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another process may be building the same base
        if path.exists():
            return path
        log(
            f"pretraining the {recipe.student} student's base {path.name} ({spec.frames} frames x "
            f"{spec.epochs} epochs on the pretraining world; once, then cached)"
        )
        tmp = path.with_name(f"{path.stem}.{threading.get_ident()}.partial")
        try:
            with space_checked(path):
                info = recipe.build(spec, tmp, progress)
                info = {**info, "key": base_key(spec, recipe), "student": recipe.student}
                info["spec"] = asdict(spec)
                info["created_at"] = datetime.now(timezone.utc).isoformat()
                # the cost file first: a base on disk always has its cost beside it
                write_bytes(path.with_suffix(".json"), json.dumps(info, indent=1).encode())
                tmp.replace(path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        held = info.get("heldout")
        scored = f"; F1 {held['f1']:.3f} on {held['frames']} held-out frames" if held else ""
        log(
            f"base {path.name}: {info['seconds']:.0f} s, {info['energy_j']:.0f} J "
            f"({info['energy_source']}), reported once and never in a day's energy{scored}"
        )
    return path


def base_cost(path: str | Path) -> dict:
    """The one-off cost recorded beside a base (empty if none was recorded)."""
    info = Path(path).with_suffix(".json")
    return json.loads(info.read_text()) if info.exists() else {}
