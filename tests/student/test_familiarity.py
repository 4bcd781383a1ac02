import numpy as np

from vlmvac.student.familiarity import Familiarity, fit_familiarity


def _cloud(n, centre, seed):
    return np.random.default_rng(seed).normal(centre, 1.0, size=(n, 8)).astype(np.float32)


def test_familiar_frames_keep_their_confidence_and_strange_ones_lose_it():
    fam = fit_familiarity(_cloud(300, 0.0, 0), _cloud(60, 0.0, 1))
    near = fam.factor(_cloud(200, 0.0, 2))
    far = fam.factor(_cloud(50, 6.0, 3))
    assert np.median(near) == 1.0 and np.mean(near < 1.0) < 0.1  # tau is the 99th percentile
    assert far.max() < 0.5  # a frame unlike any training frame cannot pass a 0.9 gate
    assert ((near > 0) & (near <= 1)).all()


def test_tau_without_held_out_frames_uses_leave_one_out():
    fam = fit_familiarity(_cloud(100, 0.0, 0), None)
    assert fam.tau > 0 and fam.factor(fam.bank * fam.std + fam.mean).min() == 1.0


def test_round_trip_through_a_dict():
    fam = fit_familiarity(_cloud(50, 0.0, 0), None)
    back = Familiarity.from_dict(fam.to_dict())
    x = _cloud(10, 1.0, 5)
    np.testing.assert_array_equal(fam.factor(x), back.factor(x))


def test_one_training_frame_makes_nothing_familiar():
    fam = fit_familiarity(_cloud(1, 0.0, 0), None)
    f = fam.factor(_cloud(5, 0.0, 1))
    assert np.isfinite(f).all() and (f == 0.0).all()
