"""The candidates to beat random, each on hand-made candidates: reservoir, clusters from the data,
rare clusters kept."""

import numpy as np
import pytest

from vlmvac.config import RunConfig
from vlmvac.pipeline.backends import STRATEGIES
from vlmvac.replay import AUTO_CLUSTERS, Candidates, auto_clusters, reservoir_keys


def make_strategy(name: str, buffer_size: int, n_clusters: int = 20):
    return STRATEGIES[name](RunConfig(buffer_size=buffer_size, n_clusters=n_clusters))


def _blobs(sizes, days_of=None, dim=8, seed=0, spread=1.0):
    """Candidates in well-separated planted groups of `sizes`; each group's days drawn from
    `days_of[g]` (default 1-5); the planted group of each entry."""
    rng = np.random.default_rng(seed)
    centers = rng.normal(size=(len(sizes), dim)) * 20
    g = np.repeat(np.arange(len(sizes)), sizes)
    emb = (centers[g] + spread * rng.normal(size=(len(g), dim))).astype(np.float32)
    days_of = days_of or [range(1, 6)] * len(sizes)
    day = np.array([rng.choice(list(days_of[k])) for k in g], np.int64)
    return Candidates([f"f{i}" for i in range(len(g))], day, emb), g


def test_reservoir_keys_are_fixed_per_frame_and_seed_and_uniform():
    ids = [f"f{i}" for i in range(4000)]
    a, b = reservoir_keys(ids, 0), reservoir_keys(ids[::-1], 0)[::-1]
    np.testing.assert_array_equal(a, b)  # a frame's key does not depend on the others
    assert not np.array_equal(a, reservoir_keys(ids, 1))
    assert a.min() >= 0 and a.max() < 1 and abs(a.mean() - 0.5) < 0.02


def test_reservoir_replay_keeps_last_nights_picks_unless_a_new_frame_displaces_them():
    cands, truth = _blobs([60, 60, 60], days_of=[range(1, 3)] * 3)
    cands.day[::3] = 3  # a third of each group arrives on night 3
    old = np.flatnonzero(cands.day <= 2)
    night2 = Candidates([cands.frame_id[i] for i in old], cands.day[old], cands.features[old])
    s = make_strategy("replay-reservoir", 30, 3)
    assert s.within == "reservoir" and not s.needs_uncertainty
    first = {night2.frame_id[i] for i in s.select(night2, 2, 0).index}
    sel = s.select(cands, 3, 0)
    assert np.bincount(truth[sel.index]).tolist() == [10, 10, 10]  # the paper's equal shares
    second = {cands.frame_id[i] for i in sel.index}
    kept_old = {f for f in second if cands.day[int(f[1:])] <= 2}
    assert kept_old <= first and len(kept_old) >= 15  # an old frame only leaves, never enters
    keys = reservoir_keys(cands.frame_id, 0)
    for k in range(3):  # each cluster's picks are its smallest keys
        mine = np.flatnonzero(truth == k)
        want = {cands.frame_id[i] for i in mine[np.argsort(keys[mine])[:10]]}
        assert want == {cands.frame_id[i] for i in sel.index if truth[i] == k}
    # the paper's random draw within a cluster has no such memory
    paper = make_strategy("replay", 30, 3)
    p1 = {night2.frame_id[i] for i in paper.select(night2, 2, 0).index}
    p2 = {cands.frame_id[i] for i in paper.select(cands, 3, 0).index}
    assert not {f for f in p2 if cands.day[int(f[1:])] <= 2} <= p1


@pytest.mark.parametrize("groups", [5, 10, 30])
def test_auto_clusters_finds_the_planted_number_of_groups(groups: int) -> None:
    cands, truth = _blobs([25] * groups, spread=0.3)
    labels = auto_clusters(cands.features, seed=0)
    assert len(np.unique(labels)) == groups
    for k in range(groups):  # and the groups themselves
        assert len(np.unique(labels[truth == k])) == 1
    sel = make_strategy("replay-auto", 10 * groups).select(cands, 1, 0)
    assert np.bincount(truth[sel.index]).tolist() == [10] * groups


def test_auto_clusters_with_too_few_distinct_answers_is_one_cluster():
    x = np.repeat(np.eye(3, dtype=np.float32), 10, axis=0)  # 3 distinct rows, k from 5 up
    assert min(AUTO_CLUSTERS) > 3 and np.unique(auto_clusters(x, 0)).tolist() == [0]


def test_rare_replay_gives_a_cluster_of_one_day_the_equal_share_and_the_rest_by_size():
    days = [range(1, 6), range(1, 6), [3]]  # the third group: one room, one day
    cands, truth = _blobs([400, 200, 30], days_of=days)
    rare = make_strategy("replay-rare", 90, 3)
    counts = np.bincount(truth[rare.select(cands, 5, 0).index], minlength=3)
    assert counts.sum() == 90 and counts[2] == 30  # its equal share: 90 // 3
    assert counts[0] == pytest.approx(2 * counts[1], abs=2)  # the others by size
    by_size = np.bincount(truth[make_strategy("replay-strata", 90, 3).select(cands, 5, 0).index])
    assert by_size[2] == 8  # shares by size: its floor of 5 and 3 of the rest by size
    seen_often = _blobs([400, 200, 30])[0]  # the same sizes, the small group on every day
    counts = np.bincount(truth[rare.select(seen_often, 5, 0).index], minlength=3)
    assert counts[2] < 10  # small but not rare: its share by size
