"""How familiar a frame looks to the student: nearest-neighbour distance in its backbone features.

A detector trained on one floor is often confidently wrong on another (an unseen floor with an
unseen item reads as "nothing to avoid here, suck"). The paper's gate only asks the teacher when
no box reaches 0.9, so the student's confidence must drop on frames unlike anything it trained on.
`Familiarity` keeps a bank of pooled backbone features of the training frames and scales
confidences by min(1, (tau / d)^2), where d is a frame's distance to its nearest bank entry and
tau the 99th percentile of that distance on held-out in-distribution frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vlmvac.types import Detections

BANK_SIZE = 512
QUANTILE = 0.99
POWER = 2.0


@dataclass
class Familiarity:
    """A feature bank with its standardisation and the distance threshold tau."""

    bank: np.ndarray  # (M, D) standardised features
    mean: np.ndarray
    std: np.ndarray
    tau: float

    def distance(self, feats: np.ndarray) -> np.ndarray:
        """Distance of each row of feats to its nearest bank entry (standardised space)."""
        z = (np.asarray(feats, np.float32) - self.mean) / self.std
        d2 = (z**2).sum(1, keepdims=True) - 2 * z @ self.bank.T + (self.bank**2).sum(1)[None]
        return np.sqrt(np.maximum(d2.min(1), 0.0))

    def factor(self, feats: np.ndarray) -> np.ndarray:
        """Confidence multiplier in (0, 1]: 1 for familiar frames, falling beyond tau."""
        d = self.distance(feats)
        return np.minimum(1.0, (self.tau / np.maximum(d, 1e-6)) ** POWER).astype(np.float32)

    def to_dict(self) -> dict:
        return {"bank": self.bank, "mean": self.mean, "std": self.std, "tau": float(self.tau)}

    @classmethod
    def from_dict(cls, d: dict) -> Familiarity:
        arrays = {k: np.asarray(d[k], np.float32) for k in ("bank", "mean", "std")}
        return cls(**arrays, tau=float(d["tau"]))


def familiarity_of(bank: Familiarity | None, feats: np.ndarray, n: int) -> np.ndarray:
    """Each of `n` frames' familiarity in (0, 1] from its features (all 1: no bank yet)."""
    if bank is None or not n:
        return np.ones(n, np.float32)
    return bank.factor(feats)


class FamiliarDetector:
    """`predict` and `detect` for a student whose `_predict` gives detections and pooled
    backbone features (FEATURE_LAYERS) in one pass."""

    familiarity: Familiarity | None

    def _predict(
        self, images: list[np.ndarray] | np.ndarray, batch_size: int
    ) -> tuple[list[Detections], np.ndarray]:
        raise NotImplementedError

    def predict(
        self, images: list[np.ndarray] | np.ndarray, batch_size: int = 64
    ) -> list[Detections]:
        """Per RGB image: boxes (original pixel xyxy), confidences and classes."""
        return self._predict(images, batch_size)[0]

    def detect(
        self, images: list[np.ndarray] | np.ndarray, batch_size: int = 64
    ) -> tuple[list[Detections], np.ndarray]:
        """`predict`'s detections, plus each frame's familiarity in (0, 1] (1: no bank yet).

        The factor is for the gate only (`ood_gate`): detections and every metric use the
        student's confidences alone.
        """
        dets, feats = self._predict(images, batch_size)
        return dets, familiarity_of(self.familiarity, feats, len(dets))


def fit_familiarity(train: np.ndarray, held_out: np.ndarray | None, seed: int = 0) -> Familiarity:
    """A bank from training-frame features; tau from held-out frames (or leave-one-out)."""
    train = np.asarray(train, np.float32)
    mean, std = train.mean(0), train.std(0) + 1e-3
    rng = np.random.default_rng(seed)
    keep = rng.choice(len(train), size=min(BANK_SIZE, len(train)), replace=False)
    bank = ((train[keep] - mean) / std).astype(np.float32)
    fam = Familiarity(bank, mean, std, tau=1.0)
    if held_out is not None and len(held_out) >= 10:
        d = fam.distance(held_out)
    else:  # leave-one-out on the bank itself
        z = bank
        d2 = (z**2).sum(1, keepdims=True) - 2 * z @ z.T + (z**2).sum(1)[None]
        np.fill_diagonal(d2, np.inf)
        d = np.sqrt(np.maximum(d2.min(1), 0.0))
    d = d[np.isfinite(d)]
    # No distance to learn from (a single training frame): nothing counts as familiar.
    fam.tau = float(np.quantile(d, QUANTILE)) if len(d) else 0.0
    return fam
