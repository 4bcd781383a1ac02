import cv2
import numpy as np
import pytest

from vlmvac.sources import FolderSource, make_source


def _png(path, value):
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((20, 30, 3), value, np.uint8))


def test_folder_subfolders_are_days_and_corrupt_files_are_skipped(tmp_path):
    _png(tmp_path / "2026-01-02" / "b.png", 50)
    _png(tmp_path / "2026-01-01" / "a.png", 10)
    _png(tmp_path / "2026-01-01" / "c.jpg", 20)
    (tmp_path / "2026-01-01" / "broken.png").write_bytes(b"\x89PNG not really")
    (tmp_path / "2026-01-01" / "notes.txt").write_text("ignored")
    src = make_source(f"folder:{tmp_path}")
    day1 = src.load_day(1)
    assert [f.frame_id for f in day1.frames] == ["2026-01-01/a.png", "2026-01-01/c.jpg"]
    assert day1.frames[0].image.shape == (20, 30, 3) and day1.frames[0].truth is None
    assert [name for name, _ in day1.skipped] == ["2026-01-01/broken.png"]
    assert [f.frame_id for f in src.load_day(2).frames] == ["2026-01-02/b.png"]
    with pytest.raises(ValueError, match="no day 3"):
        src.load_day(3)


def test_flat_folder_is_one_day(tmp_path):
    _png(tmp_path / "x.png", 1)
    assert len(FolderSource(tmp_path).load_day(1).frames) == 1


def test_video_every_kth_frame(tmp_path):
    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 24))
    for i in range(25):
        w.write(np.full((24, 32, 3), i * 10, np.uint8))
    w.release()
    frames = make_source(f"video:{path}@5").load_day(1).frames
    assert [f.frame_id for f in frames] == [f"clip-{i:06d}" for i in (0, 5, 10, 15, 20)]
    assert frames[0].image.shape == (24, 32, 3)


def test_bad_specs():
    with pytest.raises(ValueError, match="unknown frame source"):
        make_source("s3://bucket")
    with pytest.raises(FileNotFoundError):
        make_source("video:/nonexistent.mp4").load_day(1)
