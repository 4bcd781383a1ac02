"""The built-in student: predict format, save/load, training, warm start, calibration."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vlmvac.metrics.detection import evaluate
from vlmvac.student import BuiltinStudent, TrainStats
from vlmvac.student.builtin import FORMAT_VERSION
from vlmvac.student.calibration import Platt, fit_platt
from vlmvac.student.loss import build_targets
from vlmvac.student.model import STRIDE, decode
from vlmvac.student.train import augment, lr_at
from vlmvac.types import AVOID, SUCK, Detections, Label, full_frame_box

SIZE = 64


@pytest.fixture(autouse=True)
def one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def toy_frames(n: int, seed: int = 0, size: int = SIZE) -> tuple[list[np.ndarray], list[Label]]:
    """Gray noise floors; even frames carry 1-2 bright squares (avoid), odd ones speckles (suck)."""
    rng = np.random.default_rng(seed)
    images, labels = [], []
    for i in range(n):
        img = rng.normal(120, 12, (size, size, 3)).clip(0, 255)
        if i % 2 == 0:
            boxes = []
            for _ in range(int(rng.integers(1, 3))):
                w = int(rng.integers(8, 16))
                x0, y0 = (int(v) for v in rng.integers(0, size - w, 2))
                img[y0 : y0 + w, x0 : x0 + w] = rng.uniform(200, 255, 3)
                boxes.append([x0, y0, x0 + w, y0 + w])
            b = np.array(boxes, np.float32)
            labels.append(Label("ring", "avoid", len(b), "toy", b, np.full(len(b), AVOID)))
        else:
            ys, xs = rng.integers(0, size, (2, 30))
            img[ys, xs] = 40
            labels.append(
                Label("crumbs", "suck", 1, "toy", full_frame_box(size, size), np.array([SUCK]))
            )
        images.append(img.astype(np.uint8))
    return images, labels


def weights(s: BuiltinStudent) -> torch.Tensor:
    return torch.cat([p.detach().flatten() for p in s.net.parameters()])


def test_predict_shapes_dtypes_and_ranges():
    s = BuiltinStudent(SIZE, seed=0)
    images, _ = toy_frames(3)
    out = s.predict(images)
    assert len(out) == 3 and all(isinstance(d, Detections) for d in out)
    for d in out:
        assert d.boxes.dtype == np.float32 and d.boxes.shape == (len(d.scores), 4)
        assert d.scores.dtype == np.float32 and d.classes.dtype == np.int64
        assert ((d.scores >= 0) & (d.scores <= 1)).all()
        assert set(d.classes.tolist()) <= {AVOID, SUCK}
        assert (np.diff(d.scores) <= 0).all()  # sorted by confidence
    # An (N, H, W, 3) array works the same as a list.
    arr_out = s.predict(np.stack(images))
    np.testing.assert_array_equal(arr_out[1].scores, out[1].scores)
    assert s.predict([]) == []
    assert s.n_params > 10_000
    assert max(d.max_score for d in out) < 0.9  # a fresh student sends every frame to the teacher


def test_other_image_sizes_map_boxes_back():
    s = BuiltinStudent(SIZE, seed=0, min_score=0.0)
    big = toy_frames(1, size=160)[0][0]
    (d,) = s.predict([big])
    assert (d.boxes >= 0).all() and (d.boxes <= 160).all()
    np.testing.assert_array_equal(d.boxes[d.classes == SUCK], full_frame_box(160, 160))
    assert s.input_size == SIZE
    assert BuiltinStudent(128).input_size == 96  # default: 3/4 of the frame side


def test_fresh_models_are_seeded():
    assert torch.equal(weights(BuiltinStudent(SIZE, seed=3)), weights(BuiltinStudent(SIZE, seed=3)))
    assert not torch.equal(
        weights(BuiltinStudent(SIZE, seed=3)), weights(BuiltinStudent(SIZE, seed=4))
    )


@pytest.mark.slow
def test_students_built_side_by_side_in_threads_are_their_seeds():
    """Runs in threads (backfill --workers) each get the weights their seed gives alone, while
    another thread seeds torch and draws from it (as a run's night does beside them)."""
    import threading

    from vlmvac.student.train import seeded

    alone = {s: weights(BuiltinStudent(SIZE, seed=s)) for s in (0, 1)}
    start, built = threading.Barrier(4), []

    def build(seed: int) -> None:
        start.wait()
        built.extend((seed, weights(BuiltinStudent(SIZE, seed=seed))) for _ in range(6))

    def reseed() -> None:
        start.wait()
        for i in range(300):
            with seeded(i):
                torch.rand(2000)

    threads = [threading.Thread(target=build, args=(s,)) for s in (0, 1, 0)]
    threads.append(threading.Thread(target=reseed))
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(built) == 18 and all(torch.equal(w, alone[s]) for s, w in built)


def test_training_draws_nothing_from_torchs_global_rng():
    """fit holds no lock while it trains: that is safe only while it leaves torch's RNG alone."""
    images, labels = toy_frames(8)
    s = BuiltinStudent(SIZE, seed=0)
    state = torch.get_rng_state()
    s.fit(images, labels, epochs=2, seed=1)
    assert torch.equal(torch.get_rng_state(), state)


@pytest.mark.slow
def test_short_fit_reduces_loss_and_reports_stats():
    images, labels = toy_frames(8)
    s = BuiltinStudent(SIZE, seed=0)
    before = s.loss(images, labels)
    stats = s.fit(images, labels, epochs=25, seed=0)
    after = s.loss(images, labels)
    assert isinstance(stats, TrainStats)
    assert stats.epochs == 25 and stats.steps == 25 and stats.sample_steps == 200
    assert stats.seconds > 0 and stats.images_per_s > 0 and np.isfinite(stats.final_loss)
    assert after < 0.6 * before


@pytest.mark.slow
def test_learns_the_toy_task():
    """On unseen toy frames the fitted student finds the squares and tells suck from avoid."""
    images, labels = toy_frames(16)
    s = BuiltinStudent(SIZE, seed=0)
    s.fit(images, labels, epochs=50)
    test_images, test_labels = toy_frames(16, seed=5)
    dets = s.predict(test_images)
    assert evaluate(dets, test_labels, conf=0.5).f1 >= 0.7
    assert evaluate(dets, test_labels, conf=0.9).precision >= 0.8


def test_warm_start_continues_and_fit_is_deterministic():
    images, labels = toy_frames(8)
    a, b = BuiltinStudent(SIZE, seed=0), BuiltinStudent(SIZE, seed=0)
    a.fit(images, labels, epochs=2, seed=1)
    b.fit(images, labels, epochs=2, seed=1)
    assert torch.equal(weights(a), weights(b))  # same start, data and seed: same weights
    fresh = weights(BuiltinStudent(SIZE, seed=0))
    before = weights(a)
    a.fit(images, labels, epochs=2, seed=1)
    assert not torch.equal(weights(a), before)  # a second fit moves on from the trained weights
    assert not torch.equal(weights(a), fresh)
    assert (weights(a) - before).abs().max() < (before - fresh).abs().max() * 10


def test_max_seconds_stops_early():
    images, labels = toy_frames(8)
    stats = BuiltinStudent(SIZE).fit(images, labels, epochs=10_000, max_seconds=0.5)
    assert stats.epochs < 10_000 and stats.seconds < 5.0


def test_progress_bar_runs():
    images, labels = toy_frames(4)
    assert BuiltinStudent(SIZE).fit(images, labels, epochs=1, progress=True).steps == 1


def test_save_load_round_trip(tmp_path):
    images, labels = toy_frames(8)
    s = BuiltinStudent(SIZE, seed=0)
    s.fit(images, labels, epochs=1)
    s.cal_avoid = Platt(2.5, 0.3)  # non-default calibration must survive too
    path = tmp_path / "student.pt"
    s.save(path)
    t = BuiltinStudent.load(path)
    assert torch.load(path, weights_only=True)["format"] == FORMAT_VERSION
    assert t.familiarity is not None and t.familiarity.tau == s.familiarity.tau
    assert (t.image_size, t.input_size, t.cal_avoid, t.cal_suck) == (
        s.image_size,
        s.input_size,
        s.cal_avoid,
        s.cal_suck,
    )
    for da, db in zip(s.predict(images), t.predict(images), strict=True):
        np.testing.assert_array_equal(da.boxes, db.boxes)
        np.testing.assert_array_equal(da.scores, db.scores)
        np.testing.assert_array_equal(da.classes, db.classes)


def test_the_separable_student_trains_saves_and_loads_as_the_default_one(tmp_path):
    images, labels = toy_frames(8)
    s = BuiltinStudent(SIZE, seed=0, arch={"separable": True})
    default = BuiltinStudent(SIZE, seed=0)
    assert s.n_params < default.n_params / 3  # depthwise 3x3 + pointwise 1x1 in the blocks
    before = s.loss(images, labels)
    s.fit(images, labels, epochs=25, seed=0)
    assert s.loss(images, labels) < 0.95 * before  # it learns (slower than the default net)
    s.save(tmp_path / "sep.pt")
    t = BuiltinStudent.load(tmp_path / "sep.pt")
    assert t.arch == {"separable": True} and t.n_params == s.n_params
    for da, db in zip(s.predict(images), t.predict(images), strict=True):
        np.testing.assert_array_equal(da.scores, db.scores)


def test_the_base_cache_key_names_the_network(monkeypatch):
    from vlmvac.student import model
    from vlmvac.student.pretrain import PretrainSpec, base_key

    key = base_key(PretrainSpec())
    monkeypatch.setitem(model.ARCH, "fpn", 24)  # another default network, the same spec
    assert base_key(PretrainSpec()) != key


def test_platt_is_monotone_and_in_unit_interval():
    z = np.linspace(-50, 50, 1001)
    for cal in [Platt(), Platt(3.0, -1.0), Platt(1e-3, 5.0)]:
        p = cal(z)
        assert ((p >= 0) & (p <= 1)).all()
        assert (np.diff(p) >= 0).all()


def test_fit_platt_recovers_known_calibration():
    rng = np.random.default_rng(0)
    z = rng.normal(0, 2, 5000)
    y = rng.random(5000) < 1 / (1 + np.exp(-(0.5 * z + 1.0)))  # truth: a=0.5, b=1
    cal = fit_platt(z, y)
    assert cal.a == pytest.approx(0.5, abs=0.08) and cal.b == pytest.approx(1.0, abs=0.15)


def test_fit_platt_stays_finite_and_increasing():
    # Perfectly separated scores: the smoothed targets keep the slope finite.
    z = np.array([-6.0, -5, -4, 4, 5, 6])
    cal = fit_platt(z, z > 0)
    assert 0 < cal.a < 50 and 0.5 < cal(np.array([6.0]))[0] < 1.0
    # Anti-correlated scores must not flip the ranking.
    assert fit_platt(z, z < 0).a > 0
    assert fit_platt(np.zeros(0), np.zeros(0, bool)) == Platt()


def test_calibrate_fits_both_heads():
    images, labels = toy_frames(8)
    s = BuiltinStudent(SIZE, seed=0)
    s.fit(images, labels, epochs=3)  # under 40 frames: calibrated on the training frames
    assert s.cal_avoid != Platt() and s.cal_suck != Platt()
    for d in s.predict(images):
        assert ((d.scores >= 0) & (d.scores <= 1)).all()


def test_targets_peak_at_centre_cell():
    box = np.array([[16, 8, 32, 24]], np.float32)  # centre (24, 16): cell (6, 4) at stride 4
    hm, reg, w = build_targets([box, np.zeros((0, 4), np.float32)], SIZE)
    assert hm[0, 0, 4, 6] == 1.0 and hm[0].max() == 1.0 and (hm[0] == 1.0).sum() == 1
    np.testing.assert_array_equal(reg[0, :, 4, 6], box[0])
    assert w[0, 0, 4, 6] > 0 and hm[1].max() == 0 and w[1].max() == 0
    # A centre on a cell border makes both neighbouring cells positives.
    hm2, _, _ = build_targets([np.array([[8, 8, 24, 24]], np.float32)], SIZE, pos_radius=0.75)
    assert (hm2[0, 0] == 1.0).sum() == 4


def test_decode_reads_boxes_at_peaks():
    hm = torch.full((1, 1, 8, 8), -9.0)
    hm[0, 0, 2, 5] = 3.0
    ltrb = torch.zeros(1, 4, 8, 8)
    ltrb[0, :, 2, 5] = torch.tensor([2.0, 1.0, 3.0, 4.0])
    logits, boxes = decode(hm, ltrb, top_k=3)
    assert logits[0, 0] == pytest.approx(3.0, abs=1e-2)
    cx, cy = 5.5 * STRIDE, 2.5 * STRIDE
    np.testing.assert_allclose(boxes[0, 0].numpy(), [cx - 2, cy - 1, cx + 3, cy + 4])


def test_augment_moves_boxes_with_pixels():
    img = np.zeros((1, SIZE, SIZE, 3), np.uint8)
    img[0, 4:12, 40:56] = 255  # a bright bar: x 40..56, y 4..12
    box = np.array([[40, 4, 56, 12]], np.float32)
    rng = np.random.default_rng(0)
    for _ in range(12):
        x, (b,) = augment(img, [box], rng)
        bright = (x[0].mean(0) > x[0].mean()).nonzero()
        ys, xs = bright[:, 0], bright[:, 1]
        np.testing.assert_array_equal(
            b[0], [xs.min().item(), ys.min().item(), xs.max().item() + 1, ys.max().item() + 1]
        )


def reference_augment(batch_u8, boxes, rng, channel_shuffle=0.0):
    """The augmentation written plainly, one float image at a time: what `augment` must equal."""
    n, s = batch_u8.shape[0], batch_u8.shape[1]
    x = torch.as_tensor(batch_u8).permute(0, 3, 1, 2).float().div_(255.0)
    imgs, out = [], []
    flips = rng.random((n, 3)) < 0.5
    shuffle = rng.random(n) < channel_shuffle
    for i in range(n):
        im, b = x[i], boxes[i].copy()
        if shuffle[i]:
            im = im[torch.from_numpy(rng.permutation(3))]
        if flips[i, 0]:
            im, b = im.transpose(1, 2), b[:, [1, 0, 3, 2]]
        if flips[i, 1]:
            im, b = im.flip(2), np.stack([s - b[:, 2], b[:, 1], s - b[:, 0], b[:, 3]], 1)
        if flips[i, 2]:
            im, b = im.flip(1), np.stack([b[:, 0], s - b[:, 3], b[:, 2], s - b[:, 1]], 1)
        imgs.append(im)
        out.append(b.astype(np.float32).reshape(-1, 4))
    x = torch.stack(imgs)
    gain = torch.from_numpy(rng.uniform(0.75, 1.25, (n, 1, 1, 1)).astype(np.float32))
    tint = torch.from_numpy(rng.uniform(0.9, 1.1, (n, 3, 1, 1)).astype(np.float32))
    contrast = torch.from_numpy(rng.uniform(0.8, 1.2, (n, 1, 1, 1)).astype(np.float32))
    mean = x.mean((1, 2, 3), keepdim=True)
    x = ((x - mean) * contrast + mean) * gain * tint
    return ((x.clamp_(0, 1) - 0.45) / 0.25).contiguous(memory_format=torch.channels_last), out


@pytest.mark.parametrize("channel_shuffle", [0.0, 0.5])
def test_augment_is_bit_identical_to_the_plain_per_image_version(channel_shuffle):
    data = np.random.default_rng(3)
    for trial in range(20):
        n = int(data.integers(1, 17))
        batch = data.integers(0, 256, (n, SIZE, SIZE, 3), dtype=np.uint8)
        boxes = [data.uniform(0, SIZE, (int(data.integers(0, 4)), 4)).astype(np.float32)]
        boxes += [data.uniform(0, SIZE, (1, 4)).astype(np.float32) for _ in range(n - 1)]
        x, bx = augment(batch, boxes, np.random.default_rng(trial), channel_shuffle)
        rx, rbx = reference_augment(batch, boxes, np.random.default_rng(trial), channel_shuffle)
        assert x.stride() == rx.stride()
        assert torch.equal(x, rx)
        for a, b in zip(bx, rbx, strict=True):
            assert a.dtype == b.dtype and np.array_equal(a, b)


def test_lr_schedule_is_one_cycle():
    assert lr_at(0.0, 1.0) == pytest.approx(0.1)
    assert lr_at(0.1, 1.0) == pytest.approx(1.0)
    assert lr_at(1.0, 1.0) == pytest.approx(0.01)
    assert lr_at(0.5, 1.0) > lr_at(0.9, 1.0)
