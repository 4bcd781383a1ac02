"""The YOLOv8n student (ultralytics): trains, predicts, saves, loads, pretrains its base, gates by
familiarity and runs a day through the CLI, all with no network."""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from vlmvac.student import yolo as yolo_mod
from vlmvac.student import yolo_ckpt, yolo_setup


@contextlib.contextmanager
def no_network() -> Iterator[list]:
    """Record and refuse every DNS lookup and socket connection made inside the block."""
    attempts: list = []

    def refuse(what: str):
        def f(*args, **kwargs):
            attempts.append((what, args[1:2] if what.startswith("socket") else args[:1]))
            raise OSError(f"network blocked in tests: {what}{args[:2]}")

        return f

    patched = {
        (socket.socket, "connect"): refuse("socket.connect"),
        (socket.socket, "connect_ex"): refuse("socket.connect_ex"),
        (socket, "create_connection"): refuse("create_connection"),
        (socket, "getaddrinfo"): refuse("getaddrinfo"),
        (socket, "gethostbyname"): refuse("gethostbyname"),
    }
    saved = {k: getattr(*k) for k in patched}
    for (obj, name), fn in patched.items():
        setattr(obj, name, fn)
    try:
        yield attempts
    finally:
        for (obj, name), fn in saved.items():
            setattr(obj, name, fn)


if importlib.util.find_spec("ultralytics") is None:
    pytest.skip("ultralytics not installed: pip install -e .[yolo]", allow_module_level=True)
with no_network() as IMPORT_ATTEMPTS:
    # as the student imports it: offline settings first, the process's print options kept (the
    # world's frame digests in tests/sources/test_homes.py hash numpy reprs)
    yolo_setup.import_ultralytics(Path(tempfile.mkdtemp(prefix="vlmvac-test-ultralytics-")))

from tiny import tiny_config  # noqa: E402

from vlmvac.pool import Pool  # noqa: E402
from vlmvac.sources.world import ROOMS, make_frames  # noqa: E402
from vlmvac.student.yolo import YoloStudent  # noqa: E402
from vlmvac.tools.export import buffer_training_set  # noqa: E402
from vlmvac.types import AVOID, SUCK, Label, full_frame_box  # noqa: E402

RUN = "yolo-s0"
SIZE = 96


def tiny_buffer(root: Path, n: int = 8) -> None:
    """n synthetic frames in a pool: a dark rectangle (avoid) on even frames, plain floor (suck)."""
    pool = Pool(root)
    rng = np.random.default_rng(0)
    exps, buf = [], []
    keys = {"run_id": RUN, "method": "replay", "seed": 0, "day": 1}
    for i in range(n):
        im = np.full((SIZE, SIZE, 3), 150, np.uint8) + rng.integers(
            0, 20, (SIZE, SIZE, 3), np.uint8
        )
        if i % 2 == 0:
            x, y = 10 + 4 * i, 20 + 3 * i
            cv2.rectangle(im, (x, y), (x + 30, y + 25), (30, 30, 160), -1)
            lab = Label(
                "ring",
                "avoid",
                1,
                "gray carpet",
                np.array([[x, y, x + 31, y + 26]], np.float32),
                np.array([AVOID]),
            )
        else:
            lab = Label(
                "NONE", "suck", 1, "gray carpet", full_frame_box(SIZE, SIZE), np.array([SUCK])
            )
        sha = pool.images.put(im)
        exps.append(
            {
                **keys,
                "frame_id": f"f{i}",
                "image_sha": sha,
                "status": "ok",
                "item": lab.item,
                "action": lab.action,
                "count": lab.count,
                "floor": lab.floor,
                "boxes": lab.boxes.reshape(-1),
                "classes": lab.classes.tolist(),
            }
        )
        buf.append({**keys, "frame_id": f"f{i}", "image_sha": sha, "cluster": 0, "source_day": 1})
    pool.write_day("experiences", RUN, 1, exps)
    pool.write_day("buffer", RUN, 1, buf)


def test_import_made_no_network_attempt() -> None:
    assert IMPORT_ATTEMPTS == []


@pytest.mark.slow
def test_fit_predict_save_load_offline(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    import torch

    tiny_buffer(tmp_path)
    _, images, labels = buffer_training_set(tmp_path, RUN, 1)
    torch.set_num_threads(2)
    with no_network() as attempts:
        with caplog.at_level(logging.WARNING, logger="vlmvac.student.yolo"):
            student = YoloStudent(image_size=SIZE)
        assert "random init" in caplog.text
        stats = student.fit(images, labels, epochs=1, seed=0)
        assert torch.get_num_threads() == 2  # ultralytics pins threads; the adapter restores them
        assert not torch.are_deterministic_algorithms_enabled()

        # one epoch from random init rarely clears 0.01: lower the floor to see boxes at all
        monkeypatch.setattr(yolo_mod, "MIN_CONF", 1e-4)
        wide = np.ascontiguousarray(np.concatenate([images[0], images[1][:, :32]], 1)[:64])
        dets = student.predict([*images, wide], batch_size=4)
        student.save(tmp_path / "yolo.pt")
        again = YoloStudent.load(tmp_path / "yolo.pt")
        dets2 = again.predict([*images, wide], batch_size=4)
        with pytest.raises(FileNotFoundError):
            YoloStudent(weights=str(tmp_path / "yolov8n.pt"))  # a bare name must not be fetched
    assert attempts == []

    assert (stats.epochs, stats.sample_steps) == (1, len(images))
    assert stats.steps >= 1 and stats.seconds > 0 and np.isfinite(stats.final_loss)
    assert len(dets) == len(images) + 1
    assert any(len(d.scores) for d in dets)
    for d, im in zip(dets, [*images, wide], strict=True):
        h, w = im.shape[:2]
        assert d.boxes.dtype == np.float32 and d.boxes.shape == (len(d.scores), 4)
        assert d.classes.dtype == np.int64 and set(d.classes.tolist()) <= {AVOID, SUCK}
        assert np.all(d.scores >= 1e-4) and np.all(d.scores <= 1)
        # boxes are in the frame's own pixels, not the 96 px letterbox
        assert np.all(d.boxes[:, [0, 2]] >= -1e-3) and np.all(d.boxes[:, [0, 2]] <= w + 1e-3)
        assert np.all(d.boxes[:, [1, 3]] >= -1e-3) and np.all(d.boxes[:, [1, 3]] <= h + 1e-3)
    assert again.image_size == SIZE  # read back from the checkpoint's training args
    for a, b in zip(dets, dets2, strict=True):
        np.testing.assert_allclose(a.scores, b.scores, atol=1e-3)
        np.testing.assert_allclose(a.boxes, b.boxes, atol=0.5)


@pytest.mark.slow
def test_torch_nms_matches_ultralytics_reference() -> None:
    import torch
    import torchvision
    from ultralytics.utils.nms import TorchNMS

    from vlmvac.tv_ops import nms_cpu

    g = torch.Generator().manual_seed(0)
    for _ in range(20):
        xy = torch.rand(200, 2, generator=g) * 100
        boxes = torch.cat([xy, xy + 5 + torch.rand(200, 2, generator=g) * 30], 1)
        scores = torch.rand(200, generator=g)
        want = TorchNMS.nms(boxes, scores, 0.5)
        assert torch.equal(nms_cpu(boxes, scores, 0.5), want)
        assert torch.equal(torchvision.ops.nms(boxes, scores, 0.5), want)
    assert nms_cpu(torch.zeros((0, 4)), torch.zeros(0), 0.5).shape == (0,)


def _cli(args: list[str], storage: Path) -> int:
    from flows.cli import main

    tiny = ["--image-size", "64", "--pretrain-frames", "16", "--pretrain-epochs", "1"]
    return main([*args, "--student", "yolov8n", *tiny, "--threads", "1", "--storage", str(storage)])


@pytest.mark.slow
def test_pretrain_builds_a_cached_yolov8n_base_with_a_fresh_head(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    import json

    import torch

    with no_network() as attempts:
        assert _cli(["pretrain"], tmp_path) == 0
    assert attempts == []
    out = capsys.readouterr().out
    (path,) = (tmp_path / "base").glob("yolov8n-base-*.pt")
    assert f"base: {path}" in out
    cost = json.loads(path.with_suffix(".json").read_text())
    assert cost["student"] == "yolov8n" and cost["epochs"] == 1 and cost["seconds"] > 0
    lines = out.splitlines()
    shown = json.loads(lines[lines.index(f"base: {path}") + 1])
    assert cost["frames"] == 16 and shown["key"] == cost["key"]
    # the base is scored on pretraining frames it never trained on, in its file and its line
    held = cost["heldout"]
    assert held["frames"] == 300 and held["conf"] == 0.9 and 0.0 <= held["f1"] <= 1.0
    assert f"F1 {held['f1']:.3f} on 300 held-out frames" in out
    stamp = path.stat().st_mtime_ns
    assert _cli(["pretrain"], tmp_path) == 0  # cached: not built again
    assert path.stat().st_mtime_ns == stamp and "pretraining" not in capsys.readouterr().out

    base = YoloStudent(weights=path)
    assert base.model.model.names == {0: "avoid", 1: "suck"} and base.familiarity is None
    fresh = YoloStudent(image_size=64).model.model.state_dict()
    state = base.model.model.state_dict()
    # the backbone learnt on the pretraining world; the last conv of each class branch is new
    assert not torch.allclose(state["model.0.conv.weight"].float(), fresh["model.0.conv.weight"])
    head = [k for k in state if k.startswith("model.22.cv3.") and k.endswith(".2.bias")]
    assert head and all(state[k].shape == (2,) for k in head)
    frames = make_frames(0, ROOMS[0], 8, 64, tag="t")
    assert max(d.max_score for d in base.predict([f.image for f in frames])) < 0.9
    # the COCO path is the user's own file, not a built base: a missing one is refused up front
    with pytest.raises(SystemExit) as e:
        _cli(["pretrain", "--student-weights", str(tmp_path / "yolov8n.pt")], tmp_path)
    assert e.value.code == 2 and "no file" in capsys.readouterr().err


@pytest.mark.slow
def test_familiarity_gate_with_yolo(tmp_path: Path) -> None:
    import torch

    from vlmvac.pipeline.day import Day

    torch.set_num_threads(1)
    # from the yaml: a base pretrained on 24 frames for 2 steps has features that tell no floor
    # apart (the real base's do: docs/real-teachers.md)
    cfg = tiny_config(tmp_path, student="yolov8n", image_size=64, holdout_frames=0, base="scratch")
    assert cfg.ood_gate == "familiarity"
    with no_network() as attempts:
        Day.run(cfg, 1)
        Day.run(cfg, 2)  # another floor than day 1's
    assert attempts == []
    pool = Pool(tmp_path)
    frames = pool.read("frames", day=2).to_pylist()
    ood = np.array([f["ood_factor"] for f in frames])
    conf = np.array([f["conf_score"] for f in frames])
    gate = np.array([f["gate_score"] for f in frames])
    assert len(frames) == cfg.frames_per_day
    assert np.all((ood > 0) & (ood <= 1)) and ood.min() < 1  # the bank of day 1 saw day 2
    np.testing.assert_allclose(gate, conf * ood, rtol=1e-5)

    # the bank rides in the checkpoint, and familiar frames score higher than unfamiliar ones
    from vlmvac.student import checkpoint_path

    student = YoloStudent.load(checkpoint_path(cfg, 2))
    assert student.familiarity is not None and student.familiarity.tau > 0
    train = make_frames(1, ROOMS[1], 8, 64, tag="a")
    seen = [f.image for f in train]
    student.fit(seen, [f.truth for f in train], epochs=1)
    other = [f.image for f in make_frames(1, ROOMS[0], 8, 64, tag="b")]
    assert student.detect(seen)[1].mean() > student.detect(other)[1].mean()

    from vlmvac.embed.image import StudentFeatures

    feats = StudentFeatures(student).extract(seen)  # what vision replay clusters
    assert feats.shape == (len(seen), student.features(seen[:1]).shape[1])
    np.testing.assert_allclose(np.linalg.norm(feats, axis=1), 1.0, rtol=1e-5)


@pytest.mark.slow
@pytest.mark.usefixtures("prefect_harness")
def test_backfill_one_day_with_yolov8n_through_the_cli(tmp_path: Path) -> None:
    import json

    from vlmvac.pipeline.runs import run_config

    args = ["backfill", "--methods", "replay", "--days", "1", "--workers", "1"]
    args += ["--frames-per-day", "10", "--epochs", "1", "--embedder", "tfidf"]
    args += ["--holdout-frames", "4", "--energy-idle-s", "0", "--no-plots"]
    assert _cli(args, tmp_path) == 0
    pool = Pool(tmp_path)
    (row,) = pool.read("daily_metrics").to_pylist()
    assert row["run_id"] == "replay-s0" and row["day"] == 1 and row["queries"] == 10
    assert 0 < row["train_samples"] <= 10 and row["failed"] == 0
    frames = pool.read("frames").to_pylist()
    # day 1 gates with the base: a fresh head, no bank yet, so every frame is asked
    assert all(f["queried"] and f["ood_factor"] == 1.0 for f in frames)
    stored = run_config(tmp_path, "replay-s0")
    assert stored.student == "yolov8n" and stored.ood_gate == "familiarity"
    assert json.loads(row["stage_seconds"])["fine_tune"] > 0
    assert list((tmp_path / "base").glob("yolov8n-base-*.pt"))
    ckpt = tmp_path / "checkpoints" / "robot-0" / "replay-s0" / "day-1.pt"
    assert YoloStudent.load(ckpt).familiarity is not None


def test_yolo_config_errors_are_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    from vlmvac.config import ConfigError, RunConfig
    from vlmvac.pipeline.backends import check

    with pytest.raises(ConfigError, match="multiple of 32"):
        check(RunConfig(student="yolov8n", image_size=100))
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "ultralytics" else real(name)
    )
    with pytest.raises(ConfigError, match=r"pip install -e \.\[yolo\]"):
        check(RunConfig(student="yolov8n"))


def test_weights_of_another_class_count_get_a_fresh_two_class_head(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    import torch
    from ultralytics import YOLO

    # stands in for COCO's yolov8n.pt: the same network with 3 classes of its own
    with yolo_setup.torch_globals(quiet=True):
        coco = YOLO("yolov8n.yaml", task="detect", verbose=False)
        from ultralytics.nn.tasks import DetectionModel

        coco.model = DetectionModel("yolov8n.yaml", nc=3, verbose=False)
    coco.model.names = {0: "cat", 1: "dog", 2: "cup"}
    coco.model.args = {"imgsz": 64}
    path = tmp_path / "three.pt"
    yolo_ckpt.save_unfitted(coco, path)
    with caplog.at_level(logging.WARNING, logger="vlmvac.student.yolo"):
        s = YoloStudent(weights=path, image_size=64)
    assert "new 2-class head" in caplog.text
    assert s.model.model.names == {0: "avoid", 1: "suck"}
    old, new = coco.model.state_dict(), s.model.model.state_dict()
    assert torch.allclose(new["model.0.conv.weight"], old["model.0.conv.weight"].half().float())
    assert new["model.22.cv3.0.2.bias"].shape == (2,)
    dets = s.predict([np.zeros((64, 64, 3), np.uint8)])
    assert all(set(d.classes.tolist()) <= {AVOID, SUCK} for d in dets)


@pytest.mark.slow
def test_import_vlmvac_makes_torchvision_importable_for_everyone() -> None:
    import subprocess
    import sys

    # transformers (sentence-transformers, OWL-ViT) imports torchvision too, not only ultralytics
    code = (
        "import vlmvac, torch, torchvision;"
        "b = torch.tensor([[0, 0, 10, 10], [1, 1, 10, 10], [20, 20, 30, 30.]]);"
        "print(torchvision.ops.nms(b, torch.tensor([0.9, 0.8, 0.7]), 0.5).tolist())"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "[0, 2]"


def test_the_recipe_names_are_the_configs() -> None:
    from vlmvac.settings import YOLO_RECIPES
    from vlmvac.student.yolo_recipe import RECIPES

    assert tuple(RECIPES) == YOLO_RECIPES


@pytest.mark.parametrize(
    ("recipe", "want"),
    [
        ("ultralytics", {}),
        ("nightly", {"warmup_epochs": 0.0, "nbs": 8, "mosaic": 0.0}),
        ("nightly-frozen", {"warmup_epochs": 0.0, "nbs": 8, "mosaic": 0.0, "freeze": 10}),
    ],
)
def test_the_recipes_options_reach_the_trainer(
    recipe: str, want: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    student = YoloStudent(image_size=64, warn_random_init=False, recipe=recipe)
    student.save(tmp_path / "w.pt")  # what the fake trainer hands back as its last.pt
    seen: dict = {}

    class Trained:
        last = str(tmp_path / "w.pt")

    def train(**kw) -> None:
        seen.update(kw)
        student.model.trainer = Trained()

    monkeypatch.setattr(student.model, "train", train)
    student.train_on(tmp_path / "data.yaml", n=8, epochs=2)
    recipe_keys = {"warmup_epochs", "nbs", "mosaic", "freeze"}
    assert {k: v for k, v in seen.items() if k in recipe_keys} == want
    assert seen["batch"] == 8 and seen["epochs"] == 2  # the night's own settings are kept


def test_a_loaded_checkpoint_trains_by_the_runs_recipe(tmp_path: Path) -> None:
    from vlmvac.student import checkpoint_path, load_student

    cfg = tiny_config(tmp_path, student="yolov8n", image_size=64, yolo_recipe="nightly")
    path = checkpoint_path(cfg, 1)
    path.parent.mkdir(parents=True)
    YoloStudent(image_size=64, warn_random_init=False).save(path)  # trained by the default
    assert load_student(cfg, 1).recipe == "nightly"
    with pytest.raises(ValueError, match="unknown YOLO recipe 'warm'"):
        YoloStudent(image_size=64, warn_random_init=False, recipe="warm")


@pytest.mark.slow
def test_a_frozen_night_trains_the_head_and_keeps_the_backbone(tmp_path: Path) -> None:
    import torch

    tiny_buffer(tmp_path)
    _, images, labels = buffer_training_set(tmp_path, RUN, 1)
    # from a checkpoint: a student built from the yaml is built anew by ultralytics' trainer
    YoloStudent(image_size=SIZE, warn_random_init=False).save(tmp_path / "base.pt")
    student = YoloStudent(tmp_path / "base.pt", image_size=SIZE, recipe="nightly-frozen")

    def layers(s: YoloStudent, first: int, last: int) -> torch.Tensor:
        net = s.model.model.model
        return torch.cat([p.detach().flatten() for m in net[first:last] for p in m.parameters()])

    backbone, head = layers(student, 0, 10).clone(), layers(student, 10, 23).clone()
    stats = student.fit(images, labels, epochs=1, seed=0)
    assert stats.epochs == 1  # ultralytics took every argument of the recipe
    assert torch.equal(layers(student, 0, 10), backbone)
    assert not torch.equal(layers(student, 10, 23), head)


def test_scores_are_calibrated_to_how_often_a_box_is_right(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from vlmvac.types import Detections

    # every box scored 0.6 is right and every box scored 0.3 is wrong, as a YOLOv8 whose scores
    # track IoU would score them at small image sizes; boxes under 0.25 are left out of the fit
    truth = np.array([[10, 10, 30, 30]], np.float32)
    wrong = np.array([[40, 40, 60, 60]], np.float32)
    boxes = np.concatenate([truth, wrong, wrong + 2])
    dets = Detections(boxes, np.array([0.6, 0.3, 0.1], np.float32), np.full(3, AVOID))
    label = Label("sock", "avoid", 1, "tiles", truth, np.array([AVOID]))
    student = YoloStudent(image_size=64, warn_random_init=False, calibration="labels")
    seen = []

    def fake_predict(images, batch_size, raw=False):
        seen.append(raw)
        return [dets] * len(images), np.zeros((len(images), 1), np.float32)

    monkeypatch.setattr(student, "_predict", fake_predict)
    student.calibrate([np.zeros((64, 64, 3), np.uint8)] * 60, [label] * 60)
    assert seen == [True]  # the map is fitted on the raw scores
    assert set(student.calibrated) == {AVOID}  # no suck box: its raw scores stand
    out = student._calibrate_scores(dets.scores, dets.classes)
    assert out[0] >= 0.9 and out[1] < 0.5 and out[2] < out[1]  # monotone, 0.9 means right
    suck = student._calibrate_scores(np.array([0.6], np.float32), np.array([SUCK]))
    assert suck[0] == pytest.approx(0.6)

    # the map rides in the checkpoint with the familiarity bank
    path = tmp_path / "s.pt"
    student.save(path)
    yolo_ckpt.write_extras(path, None, student.calibrated)
    assert YoloStudent.load(path).calibrated == student.calibrated
    none = YoloStudent(image_size=64, warn_random_init=False, calibration="none")
    monkeypatch.setattr(none, "_predict", fake_predict)
    none.calibrate([np.zeros((64, 64, 3), np.uint8)], [label])
    assert none.calibrated == {}
