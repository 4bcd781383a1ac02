"""Paired differences across seeds, and F1 per size class and floor from stored predictions."""

import numpy as np
import pytest
from tiny import tiny_config

from vlmvac.analysis.stats import (
    T975,
    by_floor,
    by_size,
    detections_of,
    paired_against,
    paired_difference,
    paired_over,
    revisits,
    run_scored,
    scored_rows,
    t_quantile,
)
from vlmvac.pipeline.day import Day
from vlmvac.pool import rows
from vlmvac.types import AVOID, SUCK, Detections, Frame, Label


@pytest.mark.parametrize("use_scipy", [True, False])
def test_paired_interval_against_a_hand_computed_case(use_scipy):
    # d = 0.04, 0.02, 0.05: mean 0.036667, sd 0.015275, se 0.0088192, t(0.975, 2) = 4.302653
    p = paired_difference(
        {0: 0.90, 1: 0.85, 2: 0.80}, {0: 0.86, 1: 0.83, 2: 0.75}, use_scipy=use_scipy
    )
    assert p.n == 3 and p.diff == pytest.approx(0.0366667, abs=1e-6)
    assert p.lo == pytest.approx(-0.0012797, abs=1e-6) and p.hi == pytest.approx(
        0.0746130, abs=1e-6
    )
    assert p.words("replay", "random").startswith(
        "replay and random tie: replay - random = +0.037 ± 0.038"
    )
    # d = 0.05, 0.04, 0.06: mean 0.05, se 0.0057735, half 0.024841; seed 3 has no pair
    p = paired_difference(
        {0: 0.75, 1: 0.74, 2: 0.76, 3: 0.9}, {0: 0.70, 1: 0.70, 2: 0.70}, use_scipy=use_scipy
    )
    assert p.n == 3 and (p.lo, p.hi) == (
        pytest.approx(0.025159, abs=1e-6),
        pytest.approx(0.074841, abs=1e-6),
    )
    assert p.words("replay", "random").startswith("replay beats random by 0.050 ± 0.025")
    assert paired_difference({0: 0.6}, {0: 0.7}).as_json() == {
        "diff": pytest.approx(-0.1),
        "lo": None,
        "hi": None,
        "n": 1,
    }
    with pytest.raises(ValueError):
        paired_difference({0: 0.6}, {1: 0.7})


def test_t_table_matches_scipy():
    stats = pytest.importorskip("scipy.stats")
    for df in range(1, 31):
        assert T975[df - 1] == pytest.approx(stats.t.ppf(0.975, df), abs=1e-6)
        assert t_quantile(df, use_scipy=False) == T975[df - 1]


def _lab(item, size, floor, boxes, classes):
    return Label(
        item, "avoid", len(boxes), floor, np.asarray(boxes, np.float32), np.asarray(classes), size
    )


def _dets(boxes, scores, classes):
    return Detections(
        np.asarray(boxes, np.float32).reshape(-1, 4),
        np.asarray(scores, np.float32),
        np.asarray(classes),
    )


def test_f1_per_size_class_and_floor():
    small = _lab("ring", "small", "cork floor", [[0, 0, 10, 10], [20, 20, 30, 30]], [AVOID, AVOID])
    large = _lab("shoe", "large", "cork floor", [[10, 10, 60, 40]], [AVOID])
    clean = Label(
        "NONE", "suck", 1, "persian rug", np.array([[0, 0, 64, 64]], np.float32), np.array([SUCK])
    )
    scored = [
        # one ring found, a false box, one ring missed; a low-confidence box is ignored
        (
            small,
            _dets(
                [[0, 0, 10, 10], [40, 40, 50, 50], [20, 20, 30, 30]], [0.95, 0.93, 0.5], [AVOID] * 3
            ),
        ),
        (large, _dets([[11, 10, 60, 41]], [0.99], [AVOID])),
        (clean, _dets([[0, 0, 64, 64]], [0.97], [SUCK])),
    ]
    sizes = by_size(scored)
    assert set(sizes) == {"small", "large"}  # the clean floor has no size
    assert (sizes["small"].tp, sizes["small"].fp, sizes["small"].fn) == (1, 1, 1)
    assert sizes["small"].f1 == pytest.approx(0.5) and sizes["large"].f1 == 1.0
    floors = by_floor(scored)
    assert (floors["cork floor"].tp, floors["cork floor"].fp, floors["cork floor"].fn) == (2, 1, 1)
    assert floors["persian rug"].f1 == 1.0
    assert by_size(scored, conf=0.4)["small"].f1 == pytest.approx(2 * 2 / 3 * 1 / (2 / 3 + 1))


def test_scored_rows_are_the_days_new_frames():
    lab = _lab("ring", "small", "cork floor", [[0, 0, 10, 10]], [AVOID])
    dets = _dets([[0, 0, 10, 10]], [0.95], [AVOID])
    frame = Frame("w7-d2-0001", np.zeros((16, 16, 3), np.uint8), 2, "cork floor", lab)
    keys = rows.run_keys("r", "replay", 0, 2)
    new = rows.frame_row(keys, frame, "sha", "world", (0.9, 0.9, 1.0), dets, False, None)
    carried = {**new, "frame_id": "w7-d1-0003"}  # deferred yesterday, gated again today
    broken = {**new, "frame_id": "w7-d2-0002", "image_sha": None}
    got = scored_rows([new, carried, broken], lambda fid, day: lab)
    assert len(got) == 1 and np.array_equal(got[0][1].boxes, detections_of(new).boxes)


def test_rescoring_a_large_run_gives_its_days_f1(tmp_path):
    # conf 0 at the gate: every stored box counts, so the untrained student's F1 is not just 0
    cfg = tiny_config(tmp_path, world="large", base="scratch", gate_threshold=0.0, holdout_frames=0)
    row = Day.run(cfg, 1)
    scored = run_scored(tmp_path, cfg.run_id)
    assert len(scored) == 14
    floors = by_floor(scored, conf=0.0)
    assert list(floors) == [row["room"]] and floors[row["room"]].f1 == pytest.approx(row["f1"])
    assert set(by_size(scored, conf=0.0)) <= {"small", "large"}


def test_revisit_days_are_the_days_of_a_room_seen_before():
    rooms = ["oak", "tile", "oak", "rug", "tile", "tile"]
    rows = [{"run_id": "a", "day": d, "room": r} for d, r in enumerate(rooms, 1)]
    rows += [{"run_id": "b", "day": 1, "room": "oak"}]
    assert revisits(rows) == {"a": {3, 5, 6}}


def test_paired_against_the_reference_method():
    per = {"replay": {0: 0.5, 1: 0.7}, "random": {0: 0.4, 1: 0.4}, "naive": {2: 0.1}}
    out = paired_against(per)
    assert set(out) == {"random"}  # naive shares no seed with replay: no pair
    assert out["random"]["diff"] == pytest.approx(0.2) and out["random"]["n"] == 2
    assert "replay" in out["random"]["words"]


def test_paired_over_the_baseline_is_each_method_minus_it():
    per = {"replay": {0: 0.5, 1: 0.7}, "random": {0: 0.4, 1: 0.4}, "replay-rare": {0: 0.3, 1: 0.5}}
    out = paired_over(per)
    assert set(out) == {"replay", "replay-rare"}
    assert out["replay"]["diff"] == pytest.approx(0.2)
    assert out["replay-rare"]["diff"] == pytest.approx(0.0) and "tie" in out["replay-rare"]["words"]
    assert paired_over({"replay": {0: 0.5}}) == {}  # no baseline: nothing to pair


def test_buffer_size_plot_is_written(tmp_path):
    from vlmvac.analysis.figures import plot_buffer_sizes

    sweep = {
        "buffer_sizes": {"100": {"replay": 0.5, "random": 0.4}, "300": {"replay": 0.6}},
        "buffer_sizes_revisit": {"100": {"replay": 0.7}, "300": {"replay": 0.8}},
    }
    path = plot_buffer_sizes(sweep, tmp_path / "report")
    assert path == tmp_path / "report" / "buffer_sizes.png"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
