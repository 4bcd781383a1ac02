"""Which experiences train tonight's student: language replay, the paper's baselines, and more.

replay         k-means over the teacher's answer embeddings, a balanced draw per cluster (the paper)
replay-sqrt    the same clusters, each given a share of the buffer by the square root of its size
replay-strata  the same clusters as strata of a random draw: shares by size, at least a few each
replay-rainbow the paper's clusters and shares, each cluster's frames spread over the gating
               student's uncertainty (Rainbow Memory), not drawn at random
replay-reservoir the paper's clusters and shares, each cluster's frames those with the smallest
               fixed random key (a reservoir per cluster: last night's picks keep their place)
replay-auto    the paper's replay with the number of clusters chosen from the answers
               (the best silhouette of AUTO_CLUSTERS)
replay-rare    shares by size, and a cluster seen on at most RARE_DAYS days gets the paper's
               equal share (a rare item from one room on one day keeps its place)
vision-replay  the same over image features (the paper's vision baseline)
random         a uniform draw from everything queried so far, same buffer size
balanced       an equal draw per teacher-named (item, floor)
naive          only today's queried frames, warm start
cumulative     every queried frame so far, from the base model
"""

from __future__ import annotations

import hashlib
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
    # (N,) 1 - the day's gating student's top confidence on each frame, for a strategy whose
    # `needs_uncertainty` is set; None otherwise
    uncertainty: np.ndarray | None = None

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


ALLOCATIONS = ("balanced", "sqrt", "proportional")


def allocate(
    sizes: np.ndarray, buffer_size: int, rule: str = "balanced", floor: int | np.ndarray = 1
) -> np.ndarray:
    """How many of each group's `sizes` members the buffer takes: shares by `rule` (equal, by
    the square root of the size, or by the size), at least `floor` of each (one for all, or one
    per group; capped by its size),
    never more than a group has, summing to min(buffer_size, sizes.sum()) (largest remainders;
    a group's unused share goes to the others)."""
    sizes = np.asarray(sizes, np.int64)
    total = int(min(buffer_size, sizes.sum()))
    if rule not in ALLOCATIONS:
        raise ValueError(f"unknown allocation {rule!r}; choose from {', '.join(ALLOCATIONS)}")
    weight = {"balanced": np.ones(len(sizes)), "sqrt": np.sqrt(sizes), "proportional": sizes}
    w = np.where(sizes > 0, weight[rule], 0.0).astype(np.float64)
    take = np.minimum(sizes, floor)
    if take.sum() > total:  # the floor does not fit: one of each group, if that does
        take = np.minimum(sizes, 1)
    if take.sum() > total:  # more groups than the buffer holds: one each of the largest
        take = np.zeros(len(sizes), np.int64)
        take[np.argsort(-sizes, kind="stable")[:total]] = 1
        return take
    while take.sum() < total:
        open_ = (sizes - take > 0) & (w > 0)
        left = total - int(take.sum())
        share = left * np.where(open_, w, 0.0) / w[open_].sum()
        add = np.minimum(np.floor(share).astype(np.int64), sizes - take)
        if add.sum() == 0:  # the remainders: one more each to the largest shares still open
            add[np.argsort(-share, kind="stable")[: min(left, int(open_.sum()))]] = 1
        take = take + add
    return take


def spread_pick(order_key: np.ndarray, n: int) -> np.ndarray:
    """`n` positions of `order_key` spread evenly over its sorted order (Rainbow Memory: easy,
    middling and hard examples alike), as indices into it."""
    ranked = np.argsort(order_key, kind="stable")
    if n >= len(ranked):
        return np.sort(ranked)
    at = np.floor((np.arange(n) + 0.5) * len(ranked) / n).astype(np.int64)
    return np.sort(ranked[at])


def reservoir_keys(frame_ids: list[str], seed: int) -> np.ndarray:
    """A fixed uniform key in [0, 1) per frame and seed: the frames of a group with the smallest
    keys are a uniform sample of it that a new frame changes only by displacing one (bottom-k
    sampling, the reservoir's draw without its state)."""
    digest = (hashlib.blake2b(f"{seed}:{f}".encode(), digest_size=8).digest() for f in frame_ids)
    return np.fromiter((int.from_bytes(d, "big") / 2.0**64 for d in digest), np.float64)


WITHIN = ("random", "uncertainty", "reservoir")


def cluster_sample(
    labels: np.ndarray,
    buffer_size: int,
    seed: int,
    rule: str = "balanced",
    floor: int | np.ndarray = 1,
    order: np.ndarray | None = None,
    within: str = "random",
) -> np.ndarray:
    """Indices drawn per cluster in `labels` by `allocate`'s shares (`floor`: per cluster id in
    sorted order, or one for all); within a cluster at random, spread over `order` (the
    frames' uncertainty), or the smallest of `order` (their reservoir keys)."""
    if within not in WITHIN:
        raise ValueError(f"unknown draw within a cluster {within!r}; choose from {WITHIN}")
    if within != "random" and order is None:
        raise ValueError(f"a {within} draw within clusters needs each frame's key")
    rng = np.random.default_rng(seed)
    ids = np.unique(labels)
    members = [np.flatnonzero(labels == g) for g in ids]
    counts = allocate(np.array([len(m) for m in members]), buffer_size, rule, floor)
    picked = []
    for m, k in zip(members, counts):
        if k == 0:
            continue
        if within == "random":
            picked.append(rng.choice(m, size=int(k), replace=False))
        elif within == "uncertainty":
            picked.append(m[spread_pick(order[m], int(k))])
        else:
            picked.append(m[np.argsort(order[m], kind="stable")[: int(k)]])
    return np.sort(np.concatenate(picked)) if picked else np.zeros((0,), np.int64)


# The cluster counts `replay-auto` chooses among, and the rows its silhouette is scored on.
AUTO_CLUSTERS = (5, 10, 15, 20, 30, 40)
SILHOUETTE_ROWS = 2000


def auto_clusters(x: np.ndarray, seed: int, ks: tuple[int, ...] = AUTO_CLUSTERS) -> np.ndarray:
    """`kmeans_labels` at the k of `ks` whose clusters have the best silhouette (Rousseeuw 1987)
    over the distinct rows (a sample of SILHOUETTE_ROWS); one cluster when no k fits."""
    from sklearn.metrics import silhouette_score

    x = np.asarray(x)
    rows, first = np.unique(x, axis=0, return_index=True)
    sample = np.random.default_rng(seed).permutation(len(rows))[:SILHOUETTE_ROWS]
    best, best_score = np.zeros(len(x), np.int64), -np.inf
    for k in ks:
        if k >= len(rows):
            break
        labels = kmeans_labels(x, k, seed)
        on_rows = labels[first][sample]
        if len(np.unique(on_rows)) < 2:
            continue
        score = silhouette_score(rows[sample], on_rows, random_state=seed)
        if score > best_score:
            best, best_score = labels, score
    return best


RARE_DAYS = 2  # replay-rare: a cluster whose frames come from at most this many days is rare


@dataclass
class ClusterReplay:
    """The paper's replay: k-means over features, a balanced draw per cluster; or, by its
    settings, the number of clusters from the data (`auto_clusters`), shares by size
    (`allocation`), rare clusters' equal shares kept (`rare_days`), and the draw within a
    cluster (`within`: random, spread over uncertainty, or a reservoir)."""

    buffer_size: int = 300
    n_clusters: int = 20
    name: str = "replay"
    features: str | None = "language"
    warm_start: bool = True
    allocation: str = "balanced"  # ALLOCATIONS
    floor: int = 1  # at least this many of each cluster (its size, if smaller)
    within: str = "random"  # WITHIN
    auto_clusters: bool = False  # n_clusters chosen by silhouette from AUTO_CLUSTERS
    rare_days: int = 0  # clusters seen on at most this many days keep the equal share (0: off)

    @property
    def needs_uncertainty(self) -> bool:
        """Whether `select` reads `Candidates.uncertainty`."""
        return self.within == "uncertainty"

    def select(self, cands: Candidates, day: int, seed: int) -> Selection:
        if len(cands) == 0:
            return Selection(np.zeros((0,), np.int64), np.zeros((0,), np.int64))
        if self.auto_clusters:
            labels = auto_clusters(cands.features, seed + day)
        else:
            labels = kmeans_labels(cands.features, self.n_clusters, seed + day)
        draw = seed * 1000 + day
        plain = self.allocation == "balanced" and self.floor == 1 and not self.rare_days
        if plain and self.within == "random":  # the paper's
            index = balanced_sample(labels, self.buffer_size, draw)
            return Selection(index, labels[index])
        order = None
        if self.within == "uncertainty":
            order = cands.uncertainty
            if order is None:
                raise ValueError(f"{self.name} needs the candidates' uncertainty")
        elif self.within == "reservoir":
            order = reservoir_keys(cands.frame_id, seed)
        floor: int | np.ndarray = self.floor
        if self.rare_days:
            ids = np.unique(labels)
            days = np.array([len(np.unique(cands.day[labels == g])) for g in ids])
            equal = max(1, self.buffer_size // len(ids))
            floor = np.where(days <= self.rare_days, equal, self.floor)
        index = cluster_sample(
            labels, self.buffer_size, draw, self.allocation, floor, order, self.within
        )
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
