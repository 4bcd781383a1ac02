import numpy as np
import pytest

from vlmvac.config import RunConfig
from vlmvac.pipeline.backends import STRATEGIES
from vlmvac.replay import Candidates, balanced_sample


def make_strategy(name: str, buffer_size: int = 300, n_clusters: int = 20):
    return STRATEGIES[name](RunConfig(buffer_size=buffer_size, n_clusters=n_clusters))


def _cands(n_per_group=40, groups=6, days=3, dim=8, seed=0):
    rng = np.random.default_rng(seed)
    centers = rng.normal(size=(groups, dim)) * 10
    g = np.repeat(np.arange(groups), n_per_group)
    emb = (centers[g] + rng.normal(size=(len(g), dim))).astype(np.float32)
    day = rng.integers(1, days + 1, size=len(g))
    return Candidates([f"f{i}" for i in range(len(g))], day, emb, [f"item{x}" for x in g]), g


def test_balanced_sample_takes_equal_share_per_group():
    groups = np.array([0] * 100 + [1] * 50 + [2] * 3)
    idx = balanced_sample(groups, 30, seed=0)
    counts = np.bincount(groups[idx])
    assert counts.tolist() == [10, 10, 3]  # the small group gives all it has
    assert len(np.unique(idx)) == len(idx)


def test_language_replay_balances_clusters_and_respects_buffer_size():
    cands, truth = _cands()
    sel = make_strategy("replay", buffer_size=60, n_clusters=6).select(cands, day=3, seed=0)
    assert len(sel.index) == 60
    # clusters recover the planted groups, so every group contributes its share
    assert np.bincount(truth[sel.index]).tolist() == [10] * 6
    assert len(set(sel.cluster.tolist())) == 6


def test_replay_is_seeded():
    cands, _ = _cands()
    s = make_strategy("replay", 60, 6)
    a, b = s.select(cands, 3, 0), s.select(cands, 3, 0)
    np.testing.assert_array_equal(a.index, b.index)
    assert not np.array_equal(a.index, s.select(cands, 3, 1).index)


def test_naive_takes_only_today_and_cumulative_everything():
    cands, _ = _cands()
    naive, cum = make_strategy("naive"), make_strategy("cumulative")
    assert set(cands.day[naive.select(cands, 2, 0).index]) == {2}
    assert len(cum.select(cands, 3, 0).index) == len(cands)
    assert naive.warm_start and not cum.warm_start


def test_replay_with_fewer_frames_than_clusters():
    cands = Candidates(["a", "b"], np.array([1, 1]), np.eye(2, dtype=np.float32), ["x", "y"])
    sel = make_strategy("replay", 300, 20).select(cands, 1, 0)
    assert sorted(sel.index.tolist()) == [0, 1]


def test_random_draws_buffer_size_uniformly_from_everything():
    cands, _ = _cands()
    sel = make_strategy("random", buffer_size=50).select(cands, day=3, seed=0)
    assert len(sel.index) == len(np.unique(sel.index)) == 50
    assert set(cands.day[sel.index]) == {1, 2, 3}


def test_balanced_takes_equal_share_per_teacher_named_group():
    cands, truth = _cands(n_per_group=40, groups=4)
    cands.groups = [f"item{g}" for g in truth[:80]] + ["rare"] * 2 + ["item3"] * 78
    sel = make_strategy("balanced", buffer_size=40).select(cands, day=3, seed=0)
    counts = {g: sum(cands.groups[i] == g for i in sel.index) for g in set(cands.groups)}
    assert counts == {"item0": 10, "item1": 10, "item3": 10, "rare": 2}  # 40 // 4 groups


def test_vision_replay_clusters_image_features():
    s = make_strategy("vision-replay", 60, 6)
    assert s.features == "image" and make_strategy("replay").features == "language"


def test_balanced_sample_never_outgrows_the_buffer_with_more_groups_than_slots():
    import numpy as np

    from vlmvac.replay import balanced_sample

    groups = np.repeat(np.arange(50), 3)  # 50 groups of 3, a buffer of 20
    index = balanced_sample(groups, 20, seed=0)
    assert len(index) == 20 and len(set(groups[index])) == 20
    small = balanced_sample(np.repeat(np.arange(5), 10), 20, seed=0)  # 5 groups: 4 each
    assert len(small) == 20 and np.bincount(np.repeat(np.arange(5), 10)[small]).tolist() == [4] * 5


def test_allocate_shares_by_rule_with_a_floor_and_never_past_a_group():
    from vlmvac.replay import allocate

    sizes = np.array([200, 50, 8, 2])
    assert allocate(sizes, 60, "balanced").tolist() == [25, 25, 8, 2]  # small ones give all
    prop = allocate(sizes, 60, "proportional", floor=5)
    assert prop.sum() == 60 and prop[3] == 2 and prop[2] >= 5 and prop[0] >= 3 * prop[1]
    sq = allocate(sizes, 60, "sqrt")
    assert sq.sum() == 60 and sq[0] > sq[1] > sq[2]  # larger, but less than by size
    assert sq[0] < prop[0]
    assert allocate(sizes, 1000, "sqrt").tolist() == sizes.tolist()  # the buffer holds all
    assert allocate(np.array([5, 5, 5]), 2, "balanced", floor=3).tolist() in ([1, 1, 0],)
    with pytest.raises(ValueError, match="unknown allocation"):
        allocate(sizes, 10, "equal")


def test_strata_replay_keeps_rare_clusters_and_the_pools_proportions():
    """Stratified by language cluster: a rare cluster (one room, one day) keeps its floor of
    frames, and the common ones their share by size, unlike the paper's equal shares."""
    rng = np.random.default_rng(0)
    centers = rng.normal(size=(4, 8)) * 10
    g = np.repeat(np.arange(4), [400, 200, 100, 6])
    emb = (centers[g] + rng.normal(size=(len(g), 8))).astype(np.float32)
    cands = Candidates([f"f{i}" for i in range(len(g))], np.ones(len(g), np.int64), emb)
    strata = make_strategy("replay-strata", 100, 4).select(cands, 1, 0)
    counts = np.bincount(g[strata.index], minlength=4)
    assert counts.sum() == 100 and counts[3] == 5  # the rare cluster's floor
    assert counts[0] > counts[1] > counts[2] > counts[3]
    paper = np.bincount(g[make_strategy("replay", 100, 4).select(cands, 1, 0).index])
    assert paper[:3].tolist() == [25, 25, 25] and paper[3] == 6


def test_rainbow_replay_spreads_each_cluster_over_the_students_uncertainty():
    cands, truth = _cands(n_per_group=40, groups=3)
    cands.uncertainty = np.linspace(0, 1, len(cands)).astype(np.float32)[
        np.random.default_rng(1).permutation(len(cands))
    ]
    s = make_strategy("replay-rainbow", 30, 3)
    assert s.needs_uncertainty and not make_strategy("replay").needs_uncertainty
    sel = s.select(cands, 3, 0)
    assert np.bincount(truth[sel.index]).tolist() == [10, 10, 10]
    for k in range(3):  # per cluster: easy, middling and hard frames alike, not a random ten
        u = np.sort(cands.uncertainty[sel.index[truth[sel.index] == k]])
        mine = np.sort(cands.uncertainty[truth == k])
        assert u[0] <= mine[3] and u[-1] >= mine[-4]
        assert np.all(np.diff(u) > 0.5 * (mine[-1] - mine[0]) / 40)
    cands.uncertainty = None
    with pytest.raises(ValueError, match="uncertainty"):
        s.select(cands, 3, 0)
