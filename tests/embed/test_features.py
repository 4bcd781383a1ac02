"""Image feature extractors: shapes, normalisation, known answers and clear errors."""

import importlib.util

import numpy as np
import pytest

from vlmvac.embed.image import (
    ColourTextureFeatures,
    ResNet50Features,
    StudentFeatures,
    lbp_histogram,
    orientation_histogram,
)
from vlmvac.sources.world import make_frames


def test_lbp_and_orientation_known_answers():
    flat = np.full((10, 10), 100, np.uint8)
    h = lbp_histogram(flat)
    assert h.shape == (59,) and h.sum() == pytest.approx(1.0)
    assert h.max() == pytest.approx(1.0)  # every pixel: all neighbours >= centre, one pattern
    step = np.zeros((16, 16), np.uint8)
    step[:, 8:] = 200  # a vertical edge: gradient along x, orientation 0 degrees
    o = orientation_histogram(step, bins=12)
    assert o[0] == pytest.approx(1.0)


def test_colour_features_shape_and_norm():
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 256, (40, 50, 3), dtype=np.uint8) for _ in range(3)]
    feats = ColourTextureFeatures()
    x = feats.extract(images)
    assert x.shape == (3, feats.dim) and x.dtype == np.float32
    assert np.allclose(np.linalg.norm(x, axis=1), 1.0, atol=1e-5)
    assert np.array_equal(x, feats.extract(images))  # deterministic
    assert feats.extract([]).shape == (0, feats.dim)


def test_colour_features_separate_two_floors():
    gray = make_frames(0, "gray carpet", 4, image_size=64, tag="feat")
    wood = make_frames(0, "wooden floor", 4, image_size=64, tag="feat")
    x = ColourTextureFeatures().extract([f.image for f in gray + wood])
    sim = x @ x.T
    np.fill_diagonal(sim, -np.inf)
    floor = np.array([0] * 4 + [1] * 4)
    assert np.array_equal(floor[sim.argmax(1)], floor)  # every nearest neighbour: same floor
    within = sim[:4, :4][np.isfinite(sim[:4, :4])].min()
    assert within > sim[:4, 4:].max()


def test_student_features_shape_norm_and_untouched_net():
    from vlmvac.student import BuiltinStudent

    student = BuiltinStudent(image_size=32, seed=0)
    before = {k: v.clone() for k, v in student.net.state_dict().items()}
    images = [f.image for f in make_frames(0, "zigzag carpet", 3, image_size=48, tag="feat")]
    feats = StudentFeatures(student)
    x = feats.extract(images)
    assert x.shape == (3, 32 + 64 + 128) and x.dtype == np.float32
    assert np.allclose(np.linalg.norm(x, axis=1), 1.0, atol=1e-5)
    assert np.allclose(x, feats.extract(images), atol=1e-6)
    assert not student.net.training
    after = student.net.state_dict()
    assert all(np.array_equal(before[k].numpy(), after[k].numpy()) for k in before)
    assert StudentFeatures(student, layers=("s16",)).extract(images).shape == (3, 128)
    assert feats.extract([]).shape == (0, 224)
    with pytest.raises(ValueError, match="no module"):
        StudentFeatures(student, layers=("nope",))
    with pytest.raises(ValueError, match="student="):
        StudentFeatures(None)


def test_resnet50_missing_weights_is_a_clear_error(tmp_path):
    missing = tmp_path / "resnet50.pth"
    with pytest.raises(FileNotFoundError, match="ResNet50 weights file not found.*resnet50.pth"):
        ResNet50Features(missing)
    with pytest.raises(ValueError, match="weights file"):
        ResNet50Features(None)


@pytest.mark.skipif(
    importlib.util.find_spec("torchvision") is not None, reason="torchvision is installed"
)
def test_resnet50_without_torchvision_says_so(tmp_path):
    weights = tmp_path / "resnet50.pth"
    weights.write_bytes(b"not really weights")
    with pytest.raises(ImportError, match="torchvision"):
        ResNet50Features(weights)


def _fake_torchvision(monkeypatch):
    """A stand-in torchvision whose `resnet50` is a tiny conv net with a `fc` head."""
    import sys
    import types

    import torch

    def resnet50(weights=None):
        assert weights is None  # ResNet50Features must never ask for downloaded weights
        torch.manual_seed(0)
        net = torch.nn.Sequential()
        net.add_module("conv", torch.nn.Conv2d(3, 8, 3, stride=4))
        net.add_module("pool", torch.nn.AdaptiveAvgPool2d(1))
        net.add_module("flat", torch.nn.Flatten())
        net.add_module("fc", torch.nn.Linear(8, 10))
        return net

    pkg = types.ModuleType("torchvision")
    models = types.ModuleType("torchvision.models")
    models.resnet50 = resnet50
    pkg.models = models
    monkeypatch.setitem(sys.modules, "torchvision", pkg)
    monkeypatch.setitem(sys.modules, "torchvision.models", models)
    return resnet50


def test_resnet50_loads_given_weights_and_rejects_wrong_ones(tmp_path, monkeypatch):
    import torch

    build = _fake_torchvision(monkeypatch)
    net = build()
    with torch.no_grad():
        net.conv.weight.fill_(0.01)
    path = tmp_path / "w.pth"
    torch.save({"state_dict": {f"module.{k}": v for k, v in net.state_dict().items()}}, path)
    feats = ResNet50Features(path, size=32)
    assert torch.equal(feats.net.conv.weight, net.conv.weight)  # the file's weights, not random
    assert isinstance(feats.net.fc, torch.nn.Identity)
    rng = np.random.default_rng(0)
    x = feats.extract([rng.integers(0, 256, (20, 24, 3), dtype=np.uint8) for _ in range(3)])
    assert x.shape == (3, 8) and x.dtype == np.float32
    assert np.allclose(np.linalg.norm(x, axis=1), 1.0, atol=1e-5)
    bad = tmp_path / "bad.pth"
    torch.save({"conv.weight": torch.zeros(1)}, bad)
    with pytest.raises(ValueError, match="not a torchvision resnet50"):
        ResNet50Features(bad)
