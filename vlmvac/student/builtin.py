"""The built-in student: a compact CPU detector with calibrated confidences, fine-tuned warm."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from vlmvac.metrics.detection import match_boxes
from vlmvac.student.calibration import (
    CALIBRATIONS,
    Platt,
    calibration_sample,
    fit_calibration,
)
from vlmvac.student.familiarity import FamiliarDetector, Familiarity, fit_familiarity
from vlmvac.student.loss import POS_RADIUS, build_targets, detection_loss
from vlmvac.student.model import StudentNet, decode
from vlmvac.student.train import (
    TrainStats,
    autocast,
    bf16_supported,
    label_targets,
    num_threads,
    resize_images,
    seeded,
    to_tensor,
    train_loop,
)
from vlmvac.types import AVOID, SUCK, Detections, Label

if TYPE_CHECKING:
    from vlmvac.config import RunConfig

FORMAT_VERSION = 2
FEATURE_LAYERS = ("s4", "s8", "s16")  # pooled for the familiarity bank
# What a pretrained base keeps: everything but the last layer of each head (as ultralytics keeps
# every layer of a COCO YOLOv8n whose shape still fits a 2-class head).
FRESH_HEAD = ("hm.1", "suck")
# A fresh head starts near-silent, as YOLOv8's class bias does (p ~ 0.01): a random layer on
# pretrained features would otherwise be confidently random on day 1.
FRESH_PRIOR_LOGIT = -4.6


def default_input_size(image_size: int) -> int:
    """The network's input side for frames of image_size: 3/4 of it, a multiple of 16, >= 64.

    At 128 px frames, 96 px input trained 1.5x faster and reached a higher F1 at the gate within
    the same CPU time than 128 px input (bench/README.md).
    """
    return max(64, math.ceil(image_size * 0.75 / 16) * 16)


class BuiltinStudent(FamiliarDetector):
    """Centre-heatmap detector for avoid items plus a frame-level suck head, Platt-calibrated."""

    def __init__(
        self,
        image_size: int = 128,
        seed: int = 0,
        threads: int | None = None,
        *,
        top_k: int = 20,
        min_score: float = 0.02,
        calib_fraction: float = 0.2,
        lr: float = 2e-3,
        batch_size: int = 16,
        arch: dict | None = None,
        pos_radius: float = POS_RADIUS,
        input_size: int | None = None,
        train_threads: int | None = None,
        channel_shuffle: float = 0.0,
        calibration: str = "anchored",
    ):
        self.image_size = int(image_size)
        self.input_size = int(input_size or default_input_size(self.image_size))
        if self.input_size % 16:
            raise ValueError(f"input_size must be a multiple of 16, got {self.input_size}")
        self.threads = threads
        self.top_k = top_k
        self.min_score = min_score
        self.calib_fraction = calib_fraction
        self.lr = lr
        self.batch_size = batch_size
        self.arch = dict(arch or {})
        self.pos_radius = pos_radius
        self.bf16 = bf16_supported()
        self.train_threads = train_threads
        self.channel_shuffle = channel_shuffle
        if calibration not in CALIBRATIONS:
            raise ValueError(f"calibration must be one of {', '.join(CALIBRATIONS)}")
        self.calibration = calibration
        with seeded(seed):
            self.net = StudentNet(**self.arch)
        self.net = self.net.to(memory_format=torch.channels_last).eval()
        self.cal_avoid = Platt()
        self.cal_suck = Platt()
        self.familiarity: Familiarity | None = None
        self._last_features = np.zeros((0, 0), np.float32)

    @property
    def n_params(self) -> int:
        """Number of trainable parameters."""
        return sum(p.numel() for p in self.net.parameters())

    def _raw(
        self, images: Sequence[np.ndarray] | np.ndarray, batch_size: int = 64
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Uncalibrated: avoid score logits (N,K), boxes in image pixels (N,K,4), suck logits, (h, w)."""
        arr, scales = resize_images(images, self.input_size)
        logits, boxes, suck, feats = [], [], [], []
        pooled: list[torch.Tensor] = []
        hooks = [
            getattr(self.net, name).register_forward_hook(
                lambda _m, _i, out: pooled.append(out.float().mean((2, 3)))
            )
            for name in FEATURE_LAYERS
        ]
        self.net.eval()
        try:
            with num_threads(self.threads), torch.inference_mode():
                for i in range(0, len(arr), batch_size):
                    x = to_tensor(arr[i : i + batch_size])
                    pooled.clear()
                    with autocast(self.bf16):
                        hm, ltrb, s = self.net(x)
                    lg, bx = decode(hm, ltrb, self.top_k)
                    logits.append(lg.numpy())
                    boxes.append(bx.numpy())
                    suck.append(s.numpy())
                    feats.append(torch.cat(pooled, 1).numpy())
        finally:
            for h in hooks:
                h.remove()
        self._last_features = np.concatenate(feats) if feats else np.zeros((0, 0), np.float32)
        sizes = np.array([np.asarray(im).shape[:2] for im in images], np.float32).reshape(-1, 2)
        if not logits:
            k = self.top_k
            return np.zeros((0, k)), np.zeros((0, k, 4)), np.zeros(0), sizes
        boxes = np.concatenate(boxes) * np.tile(scales, 2)[:, None, :]
        boxes[..., 0::2] = np.clip(boxes[..., 0::2], 0, sizes[:, None, 1:2])
        boxes[..., 1::2] = np.clip(boxes[..., 1::2], 0, sizes[:, None, 0:1])
        return np.concatenate(logits), boxes.astype(np.float32), np.concatenate(suck), sizes

    def _predict(
        self, images: list[np.ndarray] | np.ndarray, batch_size: int
    ) -> tuple[list[Detections], np.ndarray]:
        """Avoid boxes and the full-frame suck box per image, and the pooled features."""
        logits, boxes, suck, sizes = self._raw(images, batch_size)
        p_avoid = self.cal_avoid(logits)
        p_suck = self.cal_suck(suck)
        out = []
        for i in range(len(logits)):
            keep = p_avoid[i] >= self.min_score
            h, w = sizes[i]
            b = [boxes[i][keep]]
            s = [p_avoid[i][keep]]
            c = [np.full(int(keep.sum()), AVOID, np.int64)]
            if p_suck[i] >= self.min_score:
                b.append(np.array([[0.0, 0.0, w, h]], np.float32))
                s.append(p_suck[i : i + 1])
                c.append(np.array([SUCK], np.int64))
            order = np.argsort(-np.concatenate(s), kind="stable")
            out.append(
                Detections(
                    np.concatenate(b).astype(np.float32)[order],
                    np.concatenate(s).astype(np.float32)[order],
                    np.concatenate(c)[order],
                )
            )
        return out, self._last_features

    def loss(self, images: Sequence[np.ndarray] | np.ndarray, labels: Sequence[Label]) -> float:
        """The training loss on these frames without augmentation, in eval mode."""
        arr, scales = resize_images(images, self.input_size)
        boxes, suck = label_targets(labels, scales)
        hm_t, reg_t, reg_w = (
            torch.from_numpy(a) for a in build_targets(boxes, self.input_size, self.pos_radius)
        )
        self.net.eval()
        with num_threads(self.threads), torch.inference_mode(), autocast(self.bf16):
            hm, ltrb, s = self.net(to_tensor(arr))
        total, _ = detection_loss(hm, ltrb, s, hm_t, reg_t, reg_w, torch.from_numpy(suck))
        return float(total)

    def _train_threads(self) -> int | None:
        """Threads for training: train_threads, else the student's (None: as torch is set)."""
        return self.train_threads or self.threads

    def fit(
        self,
        images: Sequence[np.ndarray] | np.ndarray,
        labels: list[Label],
        epochs: int,
        max_seconds: float | None = None,
        seed: int = 0,
        progress: bool = False,
    ) -> TrainStats:
        """Train on every frame from the current weights, then refit calibration and familiarity.

        As in the official code, the calibration frames are a sample of the training frames
        (`calib_fraction`, kept in training), so the whole buffer trains.
        """
        if len(images) != len(labels):
            raise ValueError(f"{len(images)} images for {len(labels)} labels")
        n = len(images)
        arr, scales = resize_images(images, self.input_size)
        boxes, suck = label_targets(labels, scales)
        # Training draws nothing from torch's global RNG (batch order and augmentation come from
        # numpy's rng(seed)), so no lock is held here and runs in threads train side by side.
        with num_threads(self._train_threads()):
            stats = train_loop(
                self.net,
                arr,
                boxes,
                suck,
                epochs,
                max_seconds,
                seed,
                self.lr,
                self.batch_size,
                bf16=self.bf16,
                progress=progress,
                pos_radius=self.pos_radius,
                channel_shuffle=self.channel_shuffle,
            )
        if n:
            self._raw(images)
            self.familiarity = fit_familiarity(self._last_features, None, seed)
            idx = calibration_sample(n, self.calib_fraction, seed)
            self.calibrate([images[i] for i in idx], [labels[i] for i in idx])
        return stats

    def calibrate(
        self,
        images: Sequence[np.ndarray] | np.ndarray,
        labels: Sequence[Label],
        prior: float = 0.1,
        centre: tuple[Platt, Platt] | None = None,
    ) -> None:
        """Fit the avoid-peak and suck Platt maps so a score of p is right about p of the time."""
        if len(images) == 0:
            return
        logits, boxes, suck, _ = self._raw(images)
        cand, correct = [], []
        floor = np.log(0.01 / 0.99)  # ignore hopeless peaks: they would swamp the fit
        for i, lab in enumerate(labels):
            keep = logits[i] >= floor
            ok = match_boxes(
                boxes[i][keep],
                logits[i][keep],
                np.full(int(keep.sum()), AVOID),
                lab.boxes,
                lab.classes,
            )
            cand.append(logits[i][keep])
            correct.append(ok)
        c_avoid, c_suck = centre or (None, None)
        _, is_suck = label_targets(labels, np.ones((len(labels), 2), np.float32))
        fits = (
            (np.concatenate(cand), np.concatenate(correct), c_avoid),
            (suck, is_suck > 0.5, c_suck),
        )
        self.cal_avoid, self.cal_suck = (
            fit_calibration(z, y, self.calibration, prior=prior, centre=c) for z, y, c in fits
        )

    def save(self, path: str | Path) -> None:
        """Weights, image size and calibration in one torch.save file (weights_only-loadable)."""
        torch.save(
            {
                "format": FORMAT_VERSION,
                "image_size": self.image_size,
                "state_dict": {k: v.detach().clone() for k, v in self.net.state_dict().items()},
                "cal_avoid": self.cal_avoid.to_dict(),
                "cal_suck": self.cal_suck.to_dict(),
                "familiarity": (
                    {k: torch.as_tensor(v) for k, v in self.familiarity.to_dict().items()}
                    if self.familiarity is not None
                    else None
                ),
                "options": {
                    "top_k": self.top_k,
                    "min_score": self.min_score,
                    "calib_fraction": self.calib_fraction,
                    "lr": self.lr,
                    "batch_size": self.batch_size,
                    "arch": self.arch,
                    "pos_radius": self.pos_radius,
                    "input_size": self.input_size,
                    "channel_shuffle": self.channel_shuffle,
                    "calibration": self.calibration,
                },
            },
            Path(path),
        )

    @classmethod
    def load(
        cls,
        path: str | Path,
        *,
        threads: int | None = None,
        image_size: int | None = None,
        device: str = "cpu",
    ) -> BuiltinStudent:
        """A student saved by `save`; it runs on the CPU whatever `device` says (that is YOLO's)."""
        d = torch.load(Path(path), map_location="cpu", weights_only=True)
        if d.get("format") != FORMAT_VERSION:
            raise ValueError(f"unsupported student file format {d.get('format')!r}")
        if image_size is not None and int(d["image_size"]) != image_size:
            raise ValueError(f"{path} was trained on {d['image_size']} px frames, not {image_size}")
        options = {k: v for k, v in d.get("options", {}).items() if k != "use_familiarity"}
        s = cls(int(d["image_size"]), threads=threads, **options)
        s.net.load_state_dict(d["state_dict"])
        s.net.eval()
        s.cal_avoid = Platt.from_dict(d["cal_avoid"])
        s.cal_suck = Platt.from_dict(d["cal_suck"])
        fam = d.get("familiarity")
        if fam is not None:
            s.familiarity = Familiarity.from_dict(
                {k: v.numpy() if hasattr(v, "numpy") else v for k, v in fam.items()}
            )
        return s

    @classmethod
    def from_config(cls, cfg: RunConfig, base: Path | None = None) -> BuiltinStudent:
        """The run's base: the pretrained `base` with fresh heads, or random init (None)."""
        if base is None:
            return cls(image_size=cfg.image_size, seed=cfg.seed, calibration=cfg.calibration)
        return cls.from_base(base, cfg.image_size, seed=cfg.seed, calibration=cfg.calibration)

    def follow_run(self, cfg: RunConfig) -> None:
        """Calibrate tonight as the run says, whatever the loaded checkpoint was fitted under."""
        self.calibration = cfg.calibration

    @classmethod
    def config_problem(cls, cfg: RunConfig) -> tuple[str, str] | None:
        """(field, why) when `cfg` asks what this student cannot do, else None."""
        if cfg.yolo.device != "cpu":
            return "device", "the built-in student runs on the CPU; --device cuda is for yolov8n"
        return None

    @classmethod
    def from_base(
        cls,
        path: str | Path,
        image_size: int,
        seed: int = 0,
        threads: int | None = None,
        calibration: str = "anchored",
    ) -> BuiltinStudent:
        """A new student on a pretrained backbone (`vlmvac pretrain`) with fresh suck/avoid heads.

        The base's own category head is dropped and the last layer of the avoid heatmap and the
        suck head start from the run's seed, so the new student is unsure of everything.
        """
        d = torch.load(Path(path), map_location="cpu", weights_only=True)
        options = {**d["student_options"], "calibration": calibration}
        s = cls(image_size, seed=seed, threads=threads, **options)
        state = s.net.state_dict()
        kept = {
            k: v
            for k, v in d["state_dict"].items()
            if k in state and not k.startswith(FRESH_HEAD) and v.shape == state[k].shape
        }
        state.update(kept)
        s.net.load_state_dict(state)
        with torch.no_grad():
            s.net.hm[-1].weight.mul_(0.01)
            s.net.hm[-1].bias.fill_(FRESH_PRIOR_LOGIT)
            s.net.suck.weight.zero_()
            s.net.suck.bias.fill_(FRESH_PRIOR_LOGIT)
        s.net.eval()
        return s
