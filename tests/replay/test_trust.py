"""Label checks: which stored teacher answers the buffer trains on, from the gating student."""

from __future__ import annotations

import numpy as np
import pytest
from tiny import tiny_config

from vlmvac.config import ConfigError, RunConfig
from vlmvac.pipeline.day import Day
from vlmvac.pool import Pool
from vlmvac.replay.trust import Agreement, CleanlabCheck, TrustAll
from vlmvac.types import AVOID, SUCK, Detections, Label

FULL = np.array([[0, 0, 64, 64]], np.float32)
NAIL = np.array([[10, 10, 20, 20]], np.float32)
ELSEWHERE = np.array([[40, 40, 50, 52]], np.float32)


def avoid(boxes=NAIL) -> Label:
    return Label("nails", "avoid", len(boxes), "wooden floor", boxes, np.full(len(boxes), AVOID))


def suck() -> Label:
    return Label("crumbs", "suck", 1, "wooden floor", FULL, np.array([SUCK]))


def pred(boxes, score: float, cls: int) -> Detections:
    n = len(boxes)
    return Detections(np.asarray(boxes, np.float32), np.full(n, score, np.float32), np.full(n, cls))


def test_agreement_holds_out_what_the_student_confidently_contradicts() -> None:
    check = Agreement(conf=0.5)
    cases = [
        (suck(), pred(NAIL, 0.7, AVOID), False),  # it sees an item where the label says suck
        (suck(), pred(NAIL, 0.3, AVOID), True),  # unsure: no contradiction
        (avoid(), pred(FULL, 0.8, SUCK), False),  # a safe view where the label says avoid
        (avoid(), pred(NAIL + 1, 0.9, AVOID), True),  # the same item
        (avoid(), pred(ELSEWHERE, 0.6, AVOID), False),  # an item the label has no box for
        (avoid(np.zeros((0, 4), np.float32)), pred(NAIL, 0.6, AVOID), False),
        (avoid(), Detections.empty(), True),
        (suck(), pred(FULL, 0.99, SUCK), True),
    ]
    labels, preds, want = zip(*cases)
    assert check.keep(labels, preds).tolist() == list(want)
    assert TrustAll().keep(labels, preds).all()
    assert Agreement(conf=0.95).keep(labels, preds).all()  # only the 0.99 is sure, and agrees


def test_cleanlab_flags_a_label_its_predictions_disagree_with() -> None:
    pytest.importorskip("cleanlab")
    rng = np.random.default_rng(0)

    def seen(i: int) -> Detections:  # the item (or the view) surely, a spot on the floor not
        boxes = np.concatenate([NAIL if i % 2 else FULL, ELSEWHERE + rng.uniform(-3, 3, 4)])
        scores = [rng.uniform(0.85, 0.99), rng.uniform(0.01, 0.1)]
        return Detections(boxes, np.array(scores, np.float32), np.array([1 - i % 2, AVOID]))

    labels = [avoid() if i % 2 else suck() for i in range(40)]
    preds = [seen(i) for i in range(40)]
    labels[1] = avoid(ELSEWHERE)  # a box put where no item is; the student boxes the item
    assert CleanlabCheck().threshold == 0.1  # cleanlab's own issues_from_scores default
    keep = CleanlabCheck(threshold=0.3).keep(labels, preds)
    assert keep.dtype == bool and len(keep) == 40
    assert not keep[1] and keep.sum() == 39


def test_the_option_changes_what_is_trained_on(tmp_path) -> None:
    for bad in ("vote", ""):
        with pytest.raises(ConfigError, match="label_check"):
            from vlmvac.pipeline.backends import check

            check(RunConfig(storage=tmp_path, label_check=bad))
    sizes = {}
    for name, conf in (("none", 0.5), ("agreement", 0.0)):
        cfg = tiny_config(tmp_path / name, base="scratch", holdout_frames=0, frames_per_day=20)
        cfg.label_check, cfg.label_check_conf = name, conf
        Day.run(cfg, 1)
        Day.run(cfg, 2)
        buf = Pool(cfg.storage).read("buffer", run_id=cfg.run_id, day=2)
        sizes[name] = buf.num_rows
    # at confidence 0 every box the student gives contradicts a label somewhere: fewer frames
    assert sizes["none"] > 0 and sizes["agreement"] < sizes["none"]


def test_anchored_calibration_sees_through_labels_that_miss_right_predictions() -> None:
    from vlmvac.student.calibration import anchor_reliability, fit_noisy_platt, fit_platt

    rng = np.random.default_rng(0)
    z = rng.normal(0, 2, 4000)
    right = rng.random(4000) < 1 / (1 + np.exp(-(1.5 * z + 1)))
    confirmed = right & (rng.random(4000) < 0.8)  # a label confirms a right box 80% of the time
    r = anchor_reliability(z, confirmed)
    assert 0.7 < r < 0.85
    truth, plain = fit_platt(z, right), fit_platt(z, confirmed)
    anchored = fit_noisy_platt(z, confirmed, r)
    sure = np.array([2.0, 2.5])  # where the student is sure, the plain map stays under 0.9
    assert (plain(sure) < 0.87).all() and (anchored(sure) > 0.95).all()
    assert np.abs(anchored(sure) - truth(sure)).max() < 0.03
    assert anchor_reliability(z[:10], confirmed[:10]) == 1.0  # too few to tell


def test_the_calibration_option_reaches_the_student_and_its_checkpoint(tmp_path) -> None:
    from vlmvac.student import BuiltinStudent, checkpoint_path, load_student

    for bad in ("truth", ""):
        with pytest.raises(ConfigError, match="calibration"):
            RunConfig(storage=tmp_path, calibration=bad)
    default = RunConfig(storage=tmp_path).calibration
    other = next(c for c in ("labels", "anchored") if c != default)
    cfg = RunConfig(storage=tmp_path, calibration=other, image_size=64)
    s = BuiltinStudent.from_config(cfg)
    assert s.calibration == other
    s.save(tmp_path / "s.pt")
    assert BuiltinStudent.load(tmp_path / "s.pt").calibration == other
    assert BuiltinStudent.from_config(RunConfig(storage=tmp_path)).calibration == default
    # a checkpoint is refitted under the run's calibration, whatever it was saved with
    checkpoint_path(cfg, 1).parent.mkdir(parents=True)
    s.save(checkpoint_path(cfg, 1))
    assert load_student(RunConfig(storage=tmp_path, image_size=64), 1).calibration == default
