import numpy as np

from vlmvac.replay import Candidates, balanced_sample, make_strategy


def _cands(n_per_group=40, groups=6, days=3, dim=8, seed=0):
    rng = np.random.default_rng(seed)
    centers = rng.normal(size=(groups, dim)) * 10
    g = np.repeat(np.arange(groups), n_per_group)
    emb = (centers[g] + rng.normal(size=(len(g), dim))).astype(np.float32)
    day = rng.integers(1, days + 1, size=len(g))
    return Candidates([f"f{i}" for i in range(len(g))], day, emb), g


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
    cands = Candidates(["a", "b"], np.array([1, 1]), np.eye(2, dtype=np.float32))
    sel = make_strategy("replay", 300, 20).select(cands, 1, 0)
    assert sorted(sel.index.tolist()) == [0, 1]
