"""Which experiences train tonight's student: language replay and the paper's two baselines."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass
class Candidates:
    """Every usable teacher-labelled experience of a run so far (one entry per frame)."""

    frame_id: list[str]
    day: np.ndarray  # (N,) int
    embedding: np.ndarray  # (N, D) float32; may be (N, 0) for strategies that ignore it

    def __len__(self) -> int:
        return len(self.frame_id)


@dataclass
class Selection:
    """The chosen buffer: indices into the candidates and, for clustering strategies, clusters."""

    index: np.ndarray
    cluster: np.ndarray | None = None


class Strategy(Protocol):
    """A replay strategy picks tonight's training frames from the run's history."""

    name: str
    warm_start: bool  # fine-tune yesterday's student (True) or train the base model anew (False)
    needs_embeddings: bool

    def select(self, cands: Candidates, day: int, seed: int) -> Selection: ...


def kmeans_labels(x: np.ndarray, n_clusters: int, seed: int) -> np.ndarray:
    """KMeans cluster ids for the rows of x (at most as many clusters as distinct rows)."""
    from sklearn.cluster import KMeans

    k = max(1, min(n_clusters, len(np.unique(x, axis=0))))
    return KMeans(n_clusters=k, n_init=10, random_state=seed).fit_predict(x).astype(np.int64)


def balanced_sample(groups: np.ndarray, buffer_size: int, seed: int) -> np.ndarray:
    """Take buffer_size // n_groups indices at random from each group (all of a smaller group)."""
    rng = np.random.default_rng(seed)
    ids = np.unique(groups)
    per = max(1, buffer_size // max(1, len(ids)))
    picked = [
        rng.choice(members, size=min(per, len(members)), replace=False)
        for members in (np.flatnonzero(groups == g) for g in ids)
    ]
    return np.sort(np.concatenate(picked)) if picked else np.zeros((0,), np.int64)


@dataclass
class LanguageReplay:
    """The paper's replay: k-means over answer embeddings, a balanced draw per cluster."""

    buffer_size: int = 300
    n_clusters: int = 20
    name: str = "replay"
    warm_start: bool = True
    needs_embeddings: bool = True

    def select(self, cands: Candidates, day: int, seed: int) -> Selection:
        if len(cands) == 0:
            return Selection(np.zeros((0,), np.int64), np.zeros((0,), np.int64))
        labels = kmeans_labels(cands.embedding, self.n_clusters, seed + day)
        index = balanced_sample(labels, self.buffer_size, seed * 1000 + day)
        return Selection(index, labels[index])


@dataclass
class NaiveFineTuning:
    """Baseline: only the frames queried today, fine-tuned warm from yesterday's student."""

    name: str = "naive"
    warm_start: bool = True
    needs_embeddings: bool = False

    def select(self, cands: Candidates, day: int, seed: int) -> Selection:
        return Selection(np.flatnonzero(cands.day == day))


@dataclass
class CumulativeLearning:
    """Baseline: every frame queried so far, trained from the base model each day."""

    name: str = "cumulative"
    warm_start: bool = False
    needs_embeddings: bool = False

    def select(self, cands: Candidates, day: int, seed: int) -> Selection:
        return Selection(np.flatnonzero(cands.day <= day))


def make_strategy(name: str, buffer_size: int = 300, n_clusters: int = 20) -> Strategy:
    """A strategy by method name (`replay`, `naive`, `cumulative`)."""
    if name == "replay":
        return LanguageReplay(buffer_size=buffer_size, n_clusters=n_clusters)
    if name == "naive":
        return NaiveFineTuning()
    if name == "cumulative":
        return CumulativeLearning()
    raise ValueError(f"unknown method {name!r}; choose replay, naive or cumulative")
