"""Input preparation, augmentation and the training loop of the student network."""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import torch

from vlmvac.student.loss import POS_RADIUS, build_targets, detection_loss
from vlmvac.student.model import StudentNet
from vlmvac.types import AVOID, SUCK, Label

MEAN, STD = 0.45, 0.25


@dataclass
class TrainStats:
    """What one `fit` did: full epochs, optimiser steps, images seen, wall time and last loss."""

    epochs: int
    steps: int
    sample_steps: int
    seconds: float
    images_per_s: float
    final_loss: float

    def cost(self, frames: int, meter: Any) -> dict:
        """A base's pretraining cost, as `vlmvac pretrain` reports it (meter: an EnergyMeter)."""
        return {
            "frames": frames,
            "epochs": self.epochs,
            "sample_steps": self.sample_steps,
            "seconds": round(self.seconds, 2),
            "energy_j": round(meter.joules, 1),
            "energy_source": meter.source,
            "final_loss": round(self.final_loss, 4),
        }


_BF16: bool | None = None


def bf16_supported() -> bool:
    """Whether bf16 autocast runs (and is fast, via oneDNN) on this CPU; probed once."""
    global _BF16
    if _BF16 is None:
        try:
            ok = torch.backends.mkldnn.is_available() and bool(
                torch.ops.mkldnn._is_mkldnn_bf16_supported()
            )
            if ok:
                conv = torch.nn.Conv2d(3, 4, 3)
                with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
                    conv(torch.zeros(1, 3, 8, 8))
            _BF16 = ok
        except Exception:  # any failure means: stay in fp32
            _BF16 = False
    return _BF16


def autocast(enabled: bool) -> contextlib.AbstractContextManager:
    """bf16 autocast on CPU when enabled, else a no-op."""
    if enabled:
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext()


# torch's CPU generator is one per process: runs side by side in threads (backfill --workers)
# drawing seeded initial weights at once would interleave their draws.
_SEEDED = threading.Lock()


@contextlib.contextmanager
def seeded(seed: int) -> Iterator[None]:
    """torch's global RNG seeded with `seed` inside, restored after, one thread at a time."""
    with _SEEDED, torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


@contextlib.contextmanager
def num_threads(n: int | None) -> Iterator[None]:
    """Temporarily set torch's intra-op threads (None: leave as is)."""
    if not n:
        yield
        return
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def resize_images(
    images: Sequence[np.ndarray] | np.ndarray, size: int
) -> tuple[np.ndarray, np.ndarray]:
    """Images as one uint8 array (N, size, size, 3) and each one's (sx, sy) scale back to its pixels."""
    out = np.empty((len(images), size, size, 3), np.uint8)
    scales = np.ones((len(images), 2), np.float32)
    for i, im in enumerate(images):
        im = np.asarray(im)
        if im.ndim == 2:
            im = np.repeat(im[..., None], 3, axis=2)
        h, w = im.shape[:2]
        if (h, w) != (size, size):
            interp = cv2.INTER_AREA if min(h, w) > size else cv2.INTER_LINEAR
            im = cv2.resize(im, (size, size), interpolation=interp)
            scales[i] = (w / size, h / size)
        out[i] = im[..., :3]
    return out, scales


def to_tensor(batch_u8: np.ndarray | torch.Tensor) -> torch.Tensor:
    """uint8 NHWC -> normalised float NCHW in channels_last memory."""
    x = torch.as_tensor(batch_u8).permute(0, 3, 1, 2).float().div_(255.0)
    x = (x - MEAN) / STD
    return x.contiguous(memory_format=torch.channels_last)


def label_targets(
    labels: Sequence[Label], scales: np.ndarray
) -> tuple[list[np.ndarray], np.ndarray]:
    """Avoid boxes in network pixels per frame, and the frame-level suck flag."""
    boxes, suck = [], np.zeros(len(labels), np.float32)
    for i, lab in enumerate(labels):
        cls = np.asarray(lab.classes).reshape(-1)
        b = np.asarray(lab.boxes, np.float32).reshape(-1, 4)[cls == AVOID]
        boxes.append(b / np.tile(scales[i], 2)[None, :])
        suck[i] = float(lab.action == "suck" or bool((cls == SUCK).any()))
    return boxes, suck


def augment(
    batch_u8: np.ndarray,
    boxes: list[np.ndarray],
    rng: np.random.Generator,
    channel_shuffle: float = 0.0,
) -> tuple[torch.Tensor, list[np.ndarray]]:
    """Random dihedral transform (flips, transpose) and colour jitter; boxes follow the image.

    channel_shuffle: the chance of permuting an image's RGB channels (new floor colours).
    """
    n, s = batch_u8.shape[0], batch_u8.shape[1]
    # The dihedral part moves uint8 pixels (a quarter of the float bytes) before the one
    # conversion to float; the jitter below runs on a contiguous NCHW batch, whose mean sums in
    # the same order whatever the flips were.
    moved = np.empty_like(batch_u8)
    out_boxes = []
    flips = rng.random((n, 3)) < 0.5
    shuffle = rng.random(n) < channel_shuffle
    for i in range(n):
        im, b = batch_u8[i], boxes[i].copy()
        if shuffle[i]:
            im = im[..., rng.permutation(3)]
        if flips[i, 0]:  # transpose
            im = im.transpose(1, 0, 2)
            b = b[:, [1, 0, 3, 2]]
        if flips[i, 1]:  # horizontal flip
            im = im[:, ::-1]
            b = np.stack([s - b[:, 2], b[:, 1], s - b[:, 0], b[:, 3]], 1)
        if flips[i, 2]:  # vertical flip
            im = im[::-1]
            b = np.stack([b[:, 0], s - b[:, 3], b[:, 2], s - b[:, 1]], 1)
        moved[i] = im
        out_boxes.append(b.astype(np.float32).reshape(-1, 4))
    x = torch.empty((n, 3, s, s), dtype=torch.float32)
    x.copy_(torch.from_numpy(moved).permute(0, 3, 1, 2)).div_(255.0)
    gain = torch.from_numpy(rng.uniform(0.75, 1.25, (n, 1, 1, 1)).astype(np.float32))
    tint = torch.from_numpy(rng.uniform(0.9, 1.1, (n, 3, 1, 1)).astype(np.float32))
    contrast = torch.from_numpy(rng.uniform(0.8, 1.2, (n, 1, 1, 1)).astype(np.float32))
    mean = x.mean((1, 2, 3), keepdim=True)
    x.sub_(mean).mul_(contrast).add_(mean).mul_(gain).mul_(tint).clamp_(0, 1)
    x.sub_(MEAN).div_(STD)
    return x.contiguous(memory_format=torch.channels_last), out_boxes


def adamw(params: Sequence[torch.nn.Parameter], lr: float, weight_decay: float) -> Any:
    """AdamW with its fused CPU kernel (torch >= 2.4), else the multi-tensor one."""
    try:
        return torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay, fused=True)
    except (RuntimeError, TypeError):  # older torch: no fused AdamW on the CPU
        return torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay, foreach=True)


def lr_at(frac: float, peak: float, warmup: float = 0.1) -> float:
    """One-cycle: linear warm-up from peak/10, then cosine down to peak/100."""
    frac = min(max(frac, 0.0), 1.0)
    if frac < warmup:
        return peak * (0.1 + 0.9 * frac / warmup)
    t = (frac - warmup) / (1 - warmup)
    return peak * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * t)))


def train_loop(
    net: StudentNet,
    images_u8: np.ndarray,
    boxes: list[np.ndarray],
    suck: np.ndarray,
    epochs: int,
    max_seconds: float | None = None,
    seed: int = 0,
    lr: float = 2e-3,
    batch_size: int = 16,
    weight_decay: float = 1e-4,
    bf16: bool = False,
    progress: bool = False,
    pos_radius: float = POS_RADIUS,
    channel_shuffle: float = 0.0,
    aux: Callable[[np.ndarray, list[np.ndarray]], torch.Tensor] | None = None,
    aux_params: Sequence[torch.nn.Parameter] = (),
) -> TrainStats:
    """Train in place with AdamW and a one-cycle schedule driven by steps or time, whichever is further.

    `aux(batch_indices, augmented_boxes)`, called after each forward pass, adds a loss term (e.g.
    pretraining's category head, whose parameters `aux_params` are optimised too).
    """
    n = len(images_u8)
    size = images_u8.shape[1]
    bs = min(batch_size, n)
    steps_per_epoch = max(1, n // bs)
    total = steps_per_epoch * epochs
    t0 = time.perf_counter()
    if n == 0 or total == 0:
        return TrainStats(0, 0, 0, 0.0, 0.0, float("nan"))
    rng = np.random.default_rng(seed)
    params = [*net.parameters(), *aux_params]
    opt = adamw(params, lr, weight_decay)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, desc="student fit", unit="step", leave=False)
    net.train()
    step = done_epochs = 0
    recent: list[float] = []
    stop = False
    step_time: float | None = None  # moving average, leaving out the first (warm-up) step
    last = t0
    for _ in range(epochs):
        order = rng.permutation(n)
        for k in range(steps_per_epoch):
            elapsed = time.perf_counter() - t0
            if max_seconds is not None and elapsed >= max_seconds:
                stop = True
                break
            frac = step / total
            # The schedule follows steps (reproducible) unless the time budget will cut the run
            # short; then it follows time, so the learning rate still anneals before the stop.
            if max_seconds and step_time and elapsed + (total - step) * step_time > max_seconds:
                frac = max(frac, elapsed / max_seconds)
            for g in opt.param_groups:
                g["lr"] = lr_at(frac, lr)
            idx = order[k * bs : (k + 1) * bs]
            x, bb = augment(images_u8[idx], [boxes[i] for i in idx], rng, channel_shuffle)
            hm_t, reg_t, reg_w = (torch.from_numpy(a) for a in build_targets(bb, size, pos_radius))
            with autocast(bf16):
                hm, ltrb, s_logit = net(x)
            loss, _ = detection_loss(
                hm, ltrb, s_logit, hm_t, reg_t, reg_w, torch.from_numpy(suck[idx])
            )
            if aux is not None:
                loss = loss + aux(idx, bb)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 10.0)
            opt.step()
            now = time.perf_counter()
            if step > 0:
                dt = now - last
                step_time = dt if step_time is None else 0.9 * step_time + 0.1 * dt
            last = now
            step += 1
            recent = (recent + [float(loss.detach())])[-steps_per_epoch:]
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{recent[-1]:.3f}")
        if stop:
            break
        done_epochs += 1
    if bar is not None:
        bar.close()
    net.eval()
    secs = time.perf_counter() - t0
    seen = step * bs
    return TrainStats(
        done_epochs,
        step,
        seen,
        secs,
        seen / secs if secs > 0 else 0.0,
        float(np.mean(recent)) if recent else float("nan"),
    )
