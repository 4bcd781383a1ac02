"""The paper's protocol: equal epoch budgets, one base, the paper's F1, a gate that never scores."""

import numpy as np
import pytest
import torch
from tiny import tiny_config

from vlmvac.config import PAPER_METHODS, RunConfig
from vlmvac.metrics.detection import evaluate, evaluate_paper
from vlmvac.pipeline import day as steps
from vlmvac.pipeline.backends import build_backends, check
from vlmvac.pool import Pool
from vlmvac.sources.world import make_frames
from vlmvac.student import BuiltinStudent, checkpoint_path, ensure_base, load_student, make_student
from vlmvac.student.pretrain import PretrainSpec, base_cost, base_key, base_path
from vlmvac.types import AVOID, SUCK, Detections, Label

# Equal epochs and no clock: the protocol's budget, on a tiny run.
PROTOCOL = dict(frames_per_day=16, epochs=2, max_train_seconds=None, holdout_frames=0)


def _cfg(tmp_path, **kw) -> RunConfig:
    return tiny_config(tmp_path, **{**PROTOCOL, **kw})


def _dets(boxes, scores, classes) -> Detections:
    return Detections(
        np.asarray(boxes, np.float32).reshape(-1, 4),
        np.asarray(scores, np.float32),
        np.asarray(classes, np.int64),
    )


def _label(boxes, classes) -> Label:
    return Label("x", "avoid", len(classes), "f", np.asarray(boxes, np.float32).reshape(-1, 4),
                 np.asarray(classes, np.int64))  # fmt: skip


def test_f1_paper_averages_precision_and_recall_over_the_two_classes():
    full = [0, 0, 96, 96]
    a, b, c = [10, 10, 20, 20], [40, 40, 50, 50], [70, 70, 80, 80]
    dets = [
        # frame 1: two avoid items, one found, one false avoid box, and a box below 0.9 (ignored)
        _dets([a, c, b], [0.95, 0.92, 0.5], [AVOID, AVOID, AVOID]),
        # frame 2: a suck frame, found
        _dets([full], [0.97], [SUCK]),
        # frame 3: a suck frame called avoid with confidence
        _dets([a], [0.99], [AVOID]),
    ]
    labels = [_label([a, b], [AVOID, AVOID]), _label([full], [SUCK]), _label([full], [SUCK])]
    m = evaluate_paper(dets, labels, conf=0.9)
    # avoid: tp 1, fp 2 (c, frame 3's a), 2 labels -> P 1/3, R 1/2; suck: tp 1, fp 0, 2 labels
    # -> P 1, R 1/2. Mean P = 2/3, mean R = 1/2, F1 = 2 * (2/3) * (1/2) / (2/3 + 1/2) = 4/7.
    assert m.precision == pytest.approx(2 / 3)
    assert m.recall == pytest.approx(1 / 2)
    assert m.f1 == pytest.approx(4 / 7)
    # The micro F1 pools the boxes instead: P 2/4, R 2/4.
    assert evaluate(dets, labels, conf=0.9).f1 == pytest.approx(0.5)


def test_f1_paper_skips_classes_without_labels_and_zeroes_classes_without_predictions():
    a = [10, 10, 20, 20]
    only_avoid = [_label([a], [AVOID])]
    assert evaluate_paper([_dets([a], [0.95], [AVOID])], only_avoid).f1 == pytest.approx(1.0)
    none = [_dets([], [], [])]
    m = evaluate_paper(none, only_avoid)
    assert (m.precision, m.recall, m.f1) == (0.0, 0.0, 0.0)


@pytest.mark.slow
def test_every_method_gets_the_same_epochs_and_no_clock(tmp_path):
    assert RunConfig().max_train_seconds is None  # a wall-clock cap is opt-in
    rows = []
    for method in PAPER_METHODS:
        cfg = _cfg(tmp_path, method=method)
        rows += [steps.Day.run(cfg, d) for d in (1, 2)]
    bs = 16
    for r in rows:
        n = r["train_samples"]
        per_epoch = max(1, n // min(bs, n)) * min(bs, n)
        assert r["train_sample_steps"] == PROTOCOL["epochs"] * per_epoch, r
    day2 = {r["method"]: r for r in rows if r["day"] == 2}
    # cumulative trains on everything queried so far, naive on today only
    assert day2["cumulative"]["train_samples"] > day2["naive"]["train_samples"]


@pytest.mark.slow
def test_cumulative_restarts_from_the_base_each_night(tmp_path):
    cfg = _cfg(tmp_path, method="cumulative")
    for d in (1, 2):
        steps.Day.run(cfg, d)
    # Redo night 2 by hand from the base: the same weights as the stored day-2 student.
    buf = steps.Day(cfg, 2, build_backends(cfg)).build_buffer(student=None)
    images = Pool(tmp_path).images
    student = make_student(cfg)
    student.fit([images.get(s) for s in buf.shas], buf.labels, epochs=cfg.epochs, seed=2)
    stored = BuiltinStudent.load(checkpoint_path(cfg, 2))
    for (k, v), w in zip(student.net.state_dict().items(), stored.net.state_dict().values()):
        assert torch.equal(v, w), k
    # ...and not from yesterday's student
    warm = load_student(cfg, 1)
    warm.fit([images.get(s) for s in buf.shas], buf.labels, epochs=cfg.epochs, seed=2)
    assert not all(
        torch.equal(v, w)
        for v, w in zip(warm.net.state_dict().values(), stored.net.state_dict().values())
    )


def test_base_keeps_the_pretrained_backbone_and_starts_fresh_heads(tmp_path):
    cfg = _cfg(tmp_path)
    path = ensure_base(cfg)
    base = torch.load(path, weights_only=True)["state_dict"]
    s = make_student(cfg)
    state = s.net.state_dict()
    assert torch.equal(state["stem.0.weight"], base["stem.0.weight"])
    assert torch.equal(state["box.1.weight"], base["box.1.weight"])
    assert not torch.equal(state["hm.1.weight"], base["hm.1.weight"])
    assert not torch.equal(state["suck.weight"], base["suck.weight"])
    frames = make_frames(0, "gray carpet", 8, 96)
    # fresh heads: unsure of everything, so day 1 asks the teacher about every frame
    assert max(d.max_score for d in s.predict([f.image for f in frames])) < 0.9
    scratch = make_student(_cfg(tmp_path, base="scratch"))
    assert not torch.equal(scratch.net.state_dict()["stem.0.weight"], base["stem.0.weight"])


def test_base_cache_key_and_reuse(tmp_path, monkeypatch):
    spec = PretrainSpec(image_size=96, frames=24, epochs=1)
    assert base_key(spec) == base_key(PretrainSpec(image_size=96, frames=24, epochs=1))
    for other in (
        PretrainSpec(image_size=128, frames=24, epochs=1),
        PretrainSpec(image_size=96, frames=25, epochs=1),
        PretrainSpec(image_size=96, frames=24, epochs=2),
        PretrainSpec(image_size=96, frames=24, epochs=1, seed=1),
    ):
        assert base_key(other) != base_key(spec)
    import vlmvac.sources.world.pretrain as world_pretrain

    monkeypatch.setattr(world_pretrain, "PRETRAIN_WORLD_VERSION", 999)
    assert base_key(spec) != base_key(PretrainSpec(image_size=96, frames=25, epochs=1))
    changed = base_key(spec)
    monkeypatch.undo()
    assert changed != base_key(spec)  # a new pretraining world makes a new base

    from vlmvac.student import pretrain as pt

    calls = []
    real = pt.pretrain
    monkeypatch.setattr(pt, "pretrain", lambda *a, **k: calls.append(1) or real(*a, **k))
    p1 = pt.ensure_base(tmp_path, spec, log=lambda *_: None)
    p2 = pt.ensure_base(tmp_path, spec, log=lambda *_: None)
    assert p1 == p2 == base_path(tmp_path, spec) and len(calls) == 1
    cost = pt.base_cost(p1)
    assert cost["sample_steps"] > 0 and cost["energy_source"] in ("nvml", "rapl", "estimate")


def test_a_new_student_brings_its_own_base_recipe(tmp_path, monkeypatch):
    """A student registered with a recipe in BASES gets its base built once, under its own prefix
    and key; a student with none is told how to run without one."""
    from vlmvac.student import BASES, STUDENTS, BuiltinStudent, base_spec, ensure_base
    from vlmvac.student.pretrain import BUILTIN_RECIPE, BaseRecipe

    built = []

    def build(spec, out, progress):
        built.append(spec)
        out.write_bytes(b"toy")
        return {"seconds": 0.0, "energy_j": 0.0, "energy_source": "estimate"}

    toy = BaseRecipe("toy", "toy-base", build, key_fields=lambda: {"student": "toy"})

    monkeypatch.setitem(STUDENTS, "toy", BuiltinStudent)
    monkeypatch.setitem(BASES, "toy", toy)
    monkeypatch.setitem(STUDENTS, "norecipe", BuiltinStudent)
    cfg = _cfg(tmp_path, student="toy")
    first, again = ensure_base(cfg, log=lambda *_: None), ensure_base(cfg, log=lambda *_: None)
    assert first == again and first.name.startswith("toy-base-") and len(built) == 1
    assert base_cost(first)["student"] == "toy"
    spec = base_spec(cfg)
    assert base_key(spec, toy) != base_key(spec, BUILTIN_RECIPE) == base_key(spec)
    with pytest.raises(ValueError, match="no pretraining recipe"):
        ensure_base(_cfg(tmp_path, student="norecipe"))


def _gray_student(n: int = 128, epochs: int = 10) -> BuiltinStudent:
    frames = make_frames(0, "gray carpet", n, 96, tag="train")
    s = BuiltinStudent(96, seed=0, threads=1)
    s.fit([f.image for f in frames], [f.truth for f in frames], epochs=epochs, seed=0)
    return s


@pytest.fixture(scope="module")
def gray_student() -> BuiltinStudent:
    return _gray_student()


@pytest.mark.slow
def test_metrics_never_include_the_gate_factor(tmp_path, gray_student):
    frames = make_frames(0, "wooden floor", 12, 96, tag="test")
    gray_student.familiarity.tau *= 1e-3  # everything now looks unfamiliar to the gate
    try:
        dets, ood = gray_student.detect([f.image for f in frames])
        plain = gray_student.predict([f.image for f in frames])
    finally:
        gray_student.familiarity.tau *= 1e3
    assert (ood < 0.01).all()
    for d, p in zip(dets, plain):
        np.testing.assert_array_equal(d.scores, p.scores)
    cfg = _cfg(tmp_path)
    gated = steps.Gated(
        dets, np.array([d.max_score for d in dets]) * ood, np.ones(12, bool), np.zeros(12, bool),
        np.array([d.max_score for d in dets]), ood,
    )  # fmt: skip
    ing = steps.Ingested(frames, ["x"] * 12, True)
    for f in frames:
        f.day = 1
    scores = steps.Day(cfg, 1, build_backends(cfg)).evaluate(ing, gated, [])
    assert scores.f1 == pytest.approx(evaluate(plain, [f.truth for f in frames]).f1)


@pytest.mark.slow  # its fixture trains a student for seconds
def test_gate_sends_most_frames_of_an_unseen_floor_to_the_teacher(tmp_path, gray_student):
    seen = make_frames(0, "gray carpet", 40, 96, tag="gate-seen")
    unseen = make_frames(0, "zigzag carpet", 40, 96, tag="gate-unseen")

    def query_share(frames, ood_gate: bool) -> float:
        dets, ood = gray_student.detect([f.image for f in frames])
        score = np.array([d.max_score for d in dets]) * (ood if ood_gate else 1.0)
        return float((score < 0.9).mean())

    # A student trained on one floor is confidently wrong on another: its own confidence would
    # let most unseen frames through (measured: 0 of 40). The familiarity gate asks about them.
    assert query_share(unseen, ood_gate=True) >= 0.8
    assert query_share(unseen, ood_gate=True) > query_share(unseen, ood_gate=False) + 0.3
    # ...while the floor it knows keeps the confidence-only share
    assert query_share(seen, ood_gate=True) <= query_share(seen, ood_gate=False) + 0.1
    assert query_share(seen, ood_gate=True) <= 0.5


def test_protocol_names_are_checked_when_the_config_is_made():
    for bad in ({"ood_gate": "sometimes"}, {"base": "coco"}, {"device": "tpu"}):
        with pytest.raises(ValueError, match="choose from"):
            RunConfig.from_options(**bad)
    with pytest.raises(ValueError, match="runs on the CPU"):
        check(RunConfig.from_options(device="cuda"))


def test_a_base_is_the_same_from_its_seed_whatever_the_global_rng():
    from vlmvac.student.pretrain import pretrain

    spec = PretrainSpec(image_size=64, frames=16, epochs=1)
    torch.manual_seed(123)
    a = pretrain(spec)["state_dict"]
    torch.manual_seed(456)
    b = pretrain(spec)["state_dict"]
    for k in a:
        assert torch.equal(a[k], b[k]), k
