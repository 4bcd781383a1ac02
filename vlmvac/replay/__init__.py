"""Which experiences train tonight's student: language replay, the paper's baselines, and more.

replay         k-means over the teacher's answer embeddings, a balanced draw per cluster (the paper)
vision-replay  the same over image features (the paper's vision baseline)
random         a uniform draw from everything queried so far, same buffer size
balanced       an equal draw per teacher-named (item, floor)
naive          only today's queried frames, warm start
cumulative     every queried frame so far, from the base model
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass
class Candidates:
    """Every usable teacher-labelled experience of a run so far (one entry per frame)."""

    frame_id: list[str]
    day: np.ndarray  # (N,) int
    features: np.ndarray  # (N, D) float32 of the strategy's `features` kind; (N, 0) when none
    groups: list[str] = field(default_factory=list)  # teacher-named "item | floor" per entry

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
    features: str | None  # "language" (answer embeddings), "image" (image features) or None

    def select(self, cands: Candidates, day: int, seed: int) -> Selection: ...


KMEANS_INIT = 50  # k-means++ restarts; the lowest-inertia one is kept


def kmeans_labels(x: np.ndarray, n_clusters: int, seed: int) -> np.ndarray:
    """KMeans cluster ids for the rows of x (at most as many clusters as distinct rows).

    Identical rows (answers repeat a lot) are clustered once, weighted by their count: the same
    objective, a fraction of the work. On answer embeddings lower inertia goes with purer clusters
    (correlation about -0.7 over restarts), and 10 restarts often miss the best: 50 are kept.
    """
    from sklearn.cluster import KMeans
    from threadpoolctl import threadpool_limits

    x = np.asarray(x)
    if len(x) == 0:
        return np.zeros((0,), np.int64)
    rows, inverse, counts = np.unique(x, axis=0, return_inverse=True, return_counts=True)
    k = max(1, min(n_clusters, len(rows)))
    # A few thousand points: BLAS/OpenMP threads only spin against each other (20x slower on 2 cores).
    with threadpool_limits(limits=1):
        km = KMeans(n_clusters=k, n_init=KMEANS_INIT, random_state=seed)
        km.fit(rows, sample_weight=counts.astype(np.float64))
    return km.labels_[inverse.reshape(-1)].astype(np.int64)


def balanced_sample(groups: np.ndarray, buffer_size: int, seed: int) -> np.ndarray:
    """Take buffer_size // n_groups indices at random from each group (all of a smaller group);
    past buffer_size groups, one index from each of buffer_size groups drawn at random, so the
    buffer never outgrows its size (the large world's teacher names ~1,000 item-floor pairs)."""
    rng = np.random.default_rng(seed)
    ids = np.unique(groups)
    if len(ids) > buffer_size:
        ids = np.sort(rng.choice(ids, size=buffer_size, replace=False))
    per = max(1, buffer_size // max(1, len(ids)))
    picked = [
        rng.choice(members, size=min(per, len(members)), replace=False)
        for members in (np.flatnonzero(groups == g) for g in ids)
    ]
    return np.sort(np.concatenate(picked)) if picked else np.zeros((0,), np.int64)


@dataclass
class ClusterReplay:
    """The paper's replay: k-means over features, a balanced draw per cluster."""

    buffer_size: int = 300
    n_clusters: int = 20
    name: str = "replay"
    features: str | None = "language"
    warm_start: bool = True

    def select(self, cands: Candidates, day: int, seed: int) -> Selection:
        if len(cands) == 0:
            return Selection(np.zeros((0,), np.int64), np.zeros((0,), np.int64))
        labels = kmeans_labels(cands.features, self.n_clusters, seed + day)
        index = balanced_sample(labels, self.buffer_size, seed * 1000 + day)
        return Selection(index, labels[index])


@dataclass
class RandomReplay:
    """Baseline: a uniform draw of buffer_size frames from everything queried so far."""

    buffer_size: int = 300
    name: str = "random"
    features: str | None = None
    warm_start: bool = True

    def select(self, cands: Candidates, day: int, seed: int) -> Selection:
        rng = np.random.default_rng(seed * 1000 + day)
        n = min(self.buffer_size, len(cands))
        return Selection(np.sort(rng.choice(len(cands), size=n, replace=False)))


@dataclass
class BalancedReplay:
    """Baseline: an equal draw per teacher-named (item, floor), no embeddings needed."""

    buffer_size: int = 300
    name: str = "balanced"
    features: str | None = None
    warm_start: bool = True

    def select(self, cands: Candidates, day: int, seed: int) -> Selection:
        if len(cands) == 0:
            return Selection(np.zeros((0,), np.int64))
        _, groups = np.unique(np.asarray(cands.groups), return_inverse=True)
        index = balanced_sample(groups, self.buffer_size, seed * 1000 + day)
        return Selection(index, groups[index].astype(np.int64))


@dataclass
class NaiveFineTuning:
    """Baseline: only the frames queried today, fine-tuned warm from yesterday's student."""

    name: str = "naive"
    features: str | None = None
    warm_start: bool = True

    def select(self, cands: Candidates, day: int, seed: int) -> Selection:
        return Selection(np.flatnonzero(cands.day == day))


@dataclass
class CumulativeLearning:
    """Baseline: every frame queried so far, trained from the base model each day."""

    name: str = "cumulative"
    features: str | None = None
    warm_start: bool = False

    def select(self, cands: Candidates, day: int, seed: int) -> Selection:
        return Selection(np.flatnonzero(cands.day <= day))
