"""Export labelled frames (or a night's replay buffer) as a YOLO-format detection dataset."""

from __future__ import annotations

import contextlib
import json
import re
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from vlmvac.errors import NotFound
from vlmvac.storage import StoragePath, space_checked, write_bytes
from vlmvac.types import CLASS_NAMES, Label

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def yolo_lines(label: Label, height: int, width: int) -> list[str]:
    """One `cls cx cy w h` line (normalised to [0, 1]) per box, clipped to the image."""
    boxes = np.asarray(label.boxes, np.float64).reshape(-1, 4)
    classes = np.asarray(label.classes, np.int64).reshape(-1)
    if len(boxes) != len(classes):
        raise ValueError(f"label has {len(boxes)} boxes but {len(classes)} classes")
    lines = []
    for (x1, y1, x2, y2), c in zip(boxes, classes, strict=True):
        x1, x2 = np.clip([x1, x2], 0, width)
        y1, y2 = np.clip([y1, y2], 0, height)
        if x2 <= x1 or y2 <= y1:
            continue  # degenerate (or wholly outside the image): YOLO would reject the file
        cx, cy = (x1 + x2) / 2 / width, (y1 + y2) / 2 / height
        w, h = (x2 - x1) / width, (y2 - y1) / height
        lines.append(f"{int(c)} {cx:.8g} {cy:.8g} {w:.8g} {h:.8g}")
    return lines


def read_yolo_label(path: str | Path, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """A YOLO label file back as pixel xyxy float32 boxes (N, 4) and int64 classes (N,)."""
    rows = [ln.split() for ln in Path(path).read_text().splitlines() if ln.strip()]
    if not rows:
        return np.zeros((0, 4), np.float32), np.zeros((0,), np.int64)
    a = np.asarray(rows, np.float64)
    cx, cy, w, h = a[:, 1] * width, a[:, 2] * height, a[:, 3] * width, a[:, 4] * height
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], 1)
    return boxes.astype(np.float32), a[:, 0].astype(np.int64)


def write_png(path: Path, rgb: np.ndarray) -> None:
    """Write an RGB uint8 image to `path` as a PNG, whole or not at all (temp file, rename)."""
    ok, png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError(f"could not encode {path} as a PNG")
    write_bytes(path, png.tobytes())


def _split(n: int, val_fraction: float, seed: int) -> np.ndarray:
    """A boolean mask of the frames that go to `val` (none when val_fraction is 0)."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    is_val = np.zeros(n, bool)
    if val_fraction > 0 and n >= 2:
        k = min(max(1, round(val_fraction * n)), n - 1)  # keep both splits non-empty
        is_val[np.random.default_rng(seed).permutation(n)[:k]] = True
    return is_val


def export_yolo(
    images: Sequence[np.ndarray],
    labels: Sequence[Label],
    out_dir: Path,
    names: Sequence[str] = CLASS_NAMES,
    val_fraction: float = 0.0,
    *,
    stems: Sequence[str] | None = None,
    seed: int = 0,
) -> Path:
    """Write RGB images and labels as a YOLO dataset under out_dir; returns its data.yaml."""
    if len(images) != len(labels):
        raise ValueError(f"{len(images)} images for {len(labels)} labels")
    if stems is not None and len(stems) != len(images):
        raise ValueError(f"{len(stems)} stems for {len(images)} images")
    out_dir = Path(out_dir).resolve()
    is_val = _split(len(images), val_fraction, seed)
    splits = ["train", "val"] if is_val.any() else ["train"]
    folders = [out_dir / kind / s for kind in ("images", "labels") for s in splits]
    made = [
        d for d in (out_dir, out_dir / "images", out_dir / "labels", *folders) if not d.exists()
    ]
    written: list[Path] = []
    try:
        with space_checked(out_dir):
            for d in folders:
                d.mkdir(parents=True, exist_ok=True)
            for i, (im, lab) in enumerate(zip(images, labels, strict=True)):
                im = np.asarray(im)
                if im.dtype != np.uint8 or im.ndim != 3 or im.shape[2] != 3:
                    raise ValueError(
                        f"image {i}: expected RGB uint8 (H, W, 3), got {im.dtype} {im.shape}"
                    )
                stem = f"{i:06d}"
                if stems is not None:
                    stem += "_" + _UNSAFE.sub("_", str(stems[i]))[:80]
                split = "val" if is_val[i] else "train"
                h, w = im.shape[:2]
                written.append(out_dir / "images" / split / f"{stem}.png")
                write_png(written[-1], im)
                lines = yolo_lines(lab, h, w)
                written.append(out_dir / "labels" / split / f"{stem}.txt")
                write_bytes(written[-1], "".join(ln + "\n" for ln in lines).encode())
            # JSON-quoted scalars are valid YAML and survive odd characters in paths and names
            q = json.dumps
            yaml_text = (
                f"path: {q(str(out_dir))}\n"
                "train: images/train\n"
                f"val: images/{'val' if is_val.any() else 'train'}\n"
                f"nc: {len(names)}\n"
                "names:\n" + "".join(f"  {i}: {q(str(n))}\n" for i, n in enumerate(names))
            )
            data_yaml = out_dir / "data.yaml"
            write_bytes(data_yaml, yaml_text.encode())
    except BaseException:
        # a dataset missing files would train on part of the buffer: leave none of it
        for path in written:
            path.unlink(missing_ok=True)
        for d in reversed(made):
            with contextlib.suppress(OSError):
                d.rmdir()
        raise
    return data_yaml


def buffer_training_set(
    storage: StoragePath | str, run_id: str, day: int
) -> tuple[list[str], list[np.ndarray], list[Label]]:
    """Frame ids, RGB images and teacher labels of the (run_id, day) replay buffer."""
    from vlmvac.pool import Pool
    from vlmvac.pool.rows import label_from_row

    pool = Pool(storage)
    buf = pool.read("buffer", run_id=run_id, day=day).to_pylist()
    if not buf:
        days = pool.days(run_id, "buffer")
        raise NotFound(
            f"no replay buffer for run {run_id!r} day {day} in {storage}; "
            + (f"buffer days of that run: {days}" if days else "that run has no buffer at all")
        )
    ids = sorted({r["frame_id"] for r in buf})
    wanted = set(ids)
    exps = [
        e
        for e in pool.read("experiences", run_id=run_id).to_pylist()
        if e["status"] == "ok" and e["day"] <= day and e["frame_id"] in wanted
    ]
    by_frame: dict[str, dict] = {}
    for e in exps:  # rows come in day order: a later answer for the same frame wins
        by_frame[e["frame_id"]] = e
    by_key = {(e["frame_id"], e["day"]): e for e in exps}
    frame_ids, images, labels = [], [], []
    missing = []
    for r in buf:
        e = by_key.get((r["frame_id"], r["source_day"])) or by_frame.get(r["frame_id"])
        if e is None:
            missing.append(r["frame_id"])
            continue
        labels.append(label_from_row(e))
        images.append(pool.images.get(r["image_sha"]))
        frame_ids.append(r["frame_id"])
    if missing:
        raise NotFound(
            f"run {run_id!r} day {day}: {len(missing)} buffer frame(s) have no 'ok' experience "
            f"row, e.g. {missing[:3]}"
        )
    return frame_ids, images, labels


def export_buffer(storage: StoragePath | str, run_id: str, day: int, out_dir: Path) -> Path:
    """Export the (run_id, day) replay buffer with its teacher labels as a YOLO dataset."""
    frame_ids, images, labels = buffer_training_set(storage, run_id, day)
    return export_yolo(images, labels, out_dir, stems=frame_ids)
