"""YOLO-format export of labelled frames and of a night's replay buffer."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from vlmvac.pool import Pool
from vlmvac.tools.export import export_buffer, export_yolo, read_yolo_label
from vlmvac.types import AVOID, CLASS_NAMES, SUCK, Label, full_frame_box

RUN = "replay-s0"


def avoid_label(boxes: list[list[float]]) -> Label:
    b = np.asarray(boxes, np.float32).reshape(-1, 4)
    return Label("nail", "avoid", len(b), "wooden floor", b, np.full(len(b), AVOID, np.int64))


def suck_label(h: int, w: int) -> Label:
    return Label("crumbs", "suck", 1, "gray carpet", full_frame_box(h, w), np.array([SUCK]))


def images(n: int, h: int = 64, w: int = 96) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(n)]


def test_labels_round_trip_and_data_yaml(tmp_path: Path) -> None:
    ims = images(3)
    labels = [
        avoid_label([[3.25, 7.5, 40.125, 33.0], [50.0, 10.0, 95.5, 63.75]]),
        suck_label(64, 96),
        avoid_label([]),  # no boxes: a background image with an empty label file
    ]
    data = export_yolo(ims, labels, tmp_path / "ds")
    lbl_dir, img_dir = tmp_path / "ds" / "labels" / "train", tmp_path / "ds" / "images" / "train"
    txts = sorted(lbl_dir.glob("*.txt"))
    assert [p.stem for p in txts] == [p.stem for p in sorted(img_dir.glob("*.png"))]
    assert len(txts) == 3
    for txt, lab in zip(txts, labels, strict=True):
        boxes, classes = read_yolo_label(txt, 64, 96)
        np.testing.assert_allclose(boxes, lab.boxes.reshape(-1, 4), atol=1e-4)
        np.testing.assert_array_equal(classes, lab.classes)
    assert txts[1].read_text().split() == ["1", "0.5", "0.5", "1", "1"]
    assert txts[2].read_text() == ""
    # images are stored as real RGB (PNG is BGR on disk through cv2)
    back = cv2.cvtColor(cv2.imread(str(sorted(img_dir.glob("*.png"))[0])), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(back, ims[0])

    cfg = yaml.safe_load(data.read_text())
    assert data.name == "data.yaml"
    assert Path(cfg["path"]).is_absolute() and Path(cfg["path"]) == (tmp_path / "ds").resolve()
    assert cfg["train"] == cfg["val"] == "images/train"
    assert cfg["names"] == dict(enumerate(CLASS_NAMES))
    assert cfg["nc"] == 2


def test_boxes_are_clipped_and_degenerate_ones_dropped(tmp_path: Path) -> None:
    lab = avoid_label([[-5, -5, 20, 20], [10, 10, 10, 30], [200, 0, 300, 10]])
    export_yolo(images(1), [lab], tmp_path)
    boxes, classes = read_yolo_label(next((tmp_path / "labels" / "train").glob("*.txt")), 64, 96)
    np.testing.assert_allclose(boxes, [[0, 0, 20, 20]], atol=1e-4)
    assert classes.tolist() == [AVOID]


def test_val_split(tmp_path: Path) -> None:
    data = export_yolo(images(10), [suck_label(64, 96)] * 10, tmp_path, val_fraction=0.2)
    cfg = yaml.safe_load(data.read_text())
    assert cfg["val"] == "images/val"
    assert len(list((tmp_path / "images" / "val").glob("*.png"))) == 2
    assert len(list((tmp_path / "labels" / "train").glob("*.txt"))) == 8
    with pytest.raises(ValueError, match="val_fraction"):
        export_yolo(images(2), [suck_label(64, 96)] * 2, tmp_path / "x", val_fraction=1.0)


def _exp_row(day: int, fid: str, sha: str, label: Label, status: str = "ok") -> dict:
    return {
        "run_id": RUN,
        "method": "replay",
        "seed": 0,
        "day": day,
        "frame_id": fid,
        "image_sha": sha,
        "status": status,
        "item": label.item,
        "action": label.action,
        "count": label.count,
        "floor": label.floor,
        "boxes": label.boxes.reshape(-1),
        "classes": label.classes.tolist(),
    }


def test_export_buffer_joins_experiences_across_days(tmp_path: Path) -> None:
    pool = Pool(tmp_path)
    ims = images(3)
    shas = [pool.images.put(im) for im in ims]
    avoid = avoid_label([[10, 12, 30, 40]])
    suck = suck_label(64, 96)
    # day 1: f0 (avoid, ok) and f1 (a parse error that must not be used)
    pool.write_day(
        "experiences",
        RUN,
        1,
        [
            _exp_row(1, "f0", shas[0], avoid),
            _exp_row(1, "f1", shas[1], avoid_label([]), status="parse_error"),
        ],
    )
    pool.write_day(
        "experiences",
        RUN,
        2,
        [
            _exp_row(2, "f1", shas[1], suck),
            _exp_row(2, "f2", shas[2], suck),
        ],
    )
    keys = {"run_id": RUN, "method": "replay", "seed": 0, "day": 2}
    pool.write_day(
        "buffer",
        RUN,
        2,
        [
            {**keys, "frame_id": "f0", "image_sha": shas[0], "cluster": 0, "source_day": 1},
            {**keys, "frame_id": "f1", "image_sha": shas[1], "cluster": 1, "source_day": 2},
        ],
    )
    data = export_buffer(tmp_path, RUN, 2, tmp_path / "yolo")
    txts = sorted((data.parent / "labels" / "train").glob("*.txt"))
    assert [p.stem for p in txts] == ["000000_f0", "000001_f1"]
    b0, c0 = read_yolo_label(txts[0], 64, 96)
    np.testing.assert_allclose(b0, avoid.boxes, atol=1e-4)
    assert c0.tolist() == [AVOID]
    assert txts[1].read_text().split() == ["1", "0.5", "0.5", "1", "1"]
    img = cv2.imread(str(data.parent / "images" / "train" / "000000_f0.png"))
    np.testing.assert_array_equal(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), ims[0])

    with pytest.raises(LookupError, match=r"no replay buffer .* day 1.*\[2\]"):
        export_buffer(tmp_path, RUN, 1, tmp_path / "none")
    with pytest.raises(LookupError, match="no buffer at all"):
        export_buffer(tmp_path, "other-run", 2, tmp_path / "none")
