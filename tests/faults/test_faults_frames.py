"""Frame folders that fight back (issues 11, 20): hidden, nested, empty, FIFOs, huge images, link
loops and devices are skipped into frames.error or refused with one line, never fatal."""

from __future__ import annotations

import os
import struct
import threading
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from fixtures.faults import link_loop, png

from vlmvac.pool import Pool
from vlmvac.pool.images import (
    CorruptImageError,
    ImageTooLargeError,
    decode_image_file,
    image_header_size,
)
from vlmvac.sources import FrameSourceError, make_source

# ---------------------------------------------------------------- frame folders


def test_a_subfolder_never_hides_the_images_at_the_top(tmp_path: Path) -> None:
    png(tmp_path / "a.png")
    png(tmp_path / "b.jpg")
    png(tmp_path / ".thumbs" / "a.png")  # hidden: ignored
    (tmp_path / "notes").mkdir()  # holds no images: ignored
    (tmp_path / ".DS_Store").write_bytes(b"\0\0")
    (tmp_path / ".hidden.png").write_bytes(b"junk")
    src = make_source(f"folder:{tmp_path}")
    day = src.load_day(1)
    assert [f.frame_id for f in day.frames] == ["a.png", "b.jpg"] and day.skipped == []
    png(tmp_path / "day1" / "c.png")  # images at the top and in a subfolder: ambiguous, said
    with pytest.raises(FrameSourceError, match="images at the top and in subfolders.*day1"):
        src.load_day(1)


def test_day_folders_sort_naturally_and_hidden_ones_are_skipped(tmp_path: Path) -> None:
    for name in ("day10", "day2", "day1", ".day0"):
        png(tmp_path / name / f"{name}.png")
    src = make_source(f"folder:{tmp_path}")
    assert [p.name for p in src.day_dirs()] == ["day1", "day2", "day10"]
    assert [f.frame_id for f in src.load_day(3).frames] == ["day10/day10.png"]
    png(tmp_path / "day2" / "f10.png")
    png(tmp_path / "day2" / "f9.png")
    assert [f.frame_id for f in src.load_day(2).frames] == [
        "day2/day2.png",
        "day2/f9.png",
        "day2/f10.png",
    ]


def test_an_empty_folder_is_an_error_not_a_zero_frame_day(tmp_path: Path) -> None:
    (tmp_path / "frames").mkdir()
    with pytest.raises(FrameSourceError, match="holds no image files"):
        make_source(f"folder:{tmp_path / 'frames'}").load_day(1)
    png(tmp_path / "frames" / "d1" / "a.png")
    (tmp_path / "frames" / "d2").mkdir()
    (tmp_path / "frames" / "d2" / "readme.txt").write_text("no frames tonight")
    with pytest.raises(FrameSourceError, match="day 2 folder .*d2 holds no image files"):
        make_source(f"folder:{tmp_path / 'frames'}")  # before any day runs
    src = make_source(f"folder:{tmp_path / 'frames'}", look=False)
    assert len(src.load_day(1).frames) == 1
    with pytest.raises(FrameSourceError, match="day 2 folder .*d2 holds no image files"):
        src.load_day(2)


@pytest.mark.parametrize("spec", ["folder:", "folder:{tmp}/nonexistent", "folder:{tmp}/a.png"])
def test_a_bad_folder_spec_is_one_clear_error(tmp_path: Path, spec: str) -> None:
    png(tmp_path / "a.png")
    with pytest.raises(FrameSourceError) as e:
        make_source(spec.format(tmp=tmp_path))
    text = str(e.value)
    assert "\n" not in text and ("needs a path" in text or str(tmp_path) in text)
    assert isinstance(e.value, ValueError)


def test_a_fifo_named_like_an_image_never_blocks(tmp_path: Path) -> None:
    png(tmp_path / "a.png")
    os.mkfifo(tmp_path / "cam.png")
    box: dict[str, object] = {}
    t = threading.Thread(
        target=lambda: box.update(day=make_source(f"folder:{tmp_path}").load_day(1)), daemon=True
    )
    t.start()
    t.join(timeout=60)
    assert not t.is_alive(), "reading the FIFO blocked"
    day = box["day"]
    assert [f.frame_id for f in day.frames] == ["a.png"]
    assert day.skipped == [("cam.png", "not a regular file (a FIFO, device or socket)")]
    with pytest.raises(CorruptImageError, match="not a regular file"):  # the decoder refuses too
        decode_image_file(tmp_path / "cam.png")


def _huge_png(path: Path, width: int = 20_000, height: int = 20_000) -> None:
    """A valid 1-bit grayscale PNG of width x height: small on disk, 1.2 GB as RGB."""
    row = b"\0" + b"\0" * ((width + 7) // 8)
    z = zlib.compressobj(9)
    idat = b"".join(z.compress(row) for _ in range(height)) + z.flush()

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    ihdr = struct.pack(">IIBBBBB", width, height, 1, 0, 0, 0, 0)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")
    )


def test_a_huge_image_is_skipped_from_its_header_without_decoding(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    png(tmp_path / "a.png")
    _huge_png(tmp_path / "huge.png")
    assert (tmp_path / "huge.png").stat().st_size < 2_000_000
    assert image_header_size((tmp_path / "huge.png").read_bytes()[:64]) == (20_000, 20_000)
    decoded: list[int] = []
    real = cv2.imdecode
    monkeypatch.setattr(
        cv2, "imdecode", lambda buf, flags: decoded.append(len(buf)) or real(buf, flags)
    )
    day = make_source(f"folder:{tmp_path}").load_day(1)
    assert [f.frame_id for f in day.frames] == ["a.png"] and len(decoded) == 1
    [(name, reason)] = day.skipped
    assert name == "huge.png" and "20000x20000" in reason and "limit" in reason
    with pytest.raises(ImageTooLargeError):
        decode_image_file(tmp_path / "huge.png")
    # headers of every format the folder source reads give the size cheaply
    img = np.zeros((37, 53, 3), np.uint8)
    for ext in (".png", ".jpg", ".bmp", ".webp"):
        assert image_header_size(cv2.imencode(ext, img)[1].tobytes()) == (53, 37), ext
    assert decode_image_file(tmp_path / "a.png").shape == (12, 16, 3)


# ---------------------------------------------------------------- links, devices (issue 20)


def test_link_loops_dangling_links_and_devices_are_skipped_never_fatal(tmp_path: Path) -> None:
    png(tmp_path / "a.png")
    link_loop(tmp_path / "loop.png")  # ELOOP from is_dir()/is_file()
    link_loop(tmp_path / "days")  # a loop where a day folder could be
    os.symlink(tmp_path / "gone.png", tmp_path / "dangling.png")
    os.symlink("/dev/null", tmp_path / "null.png")  # a character device
    src = make_source(f"folder:{tmp_path}")
    assert [p.name for p in src.day_dirs()] == [tmp_path.name]
    day = src.load_day(1)
    assert [f.frame_id for f in day.frames] == ["a.png"]
    why = dict(day.skipped)
    assert set(why) == {"dangling.png", "loop.png", "null.png"}
    assert "symbolic links" in why["loop.png"] and "No such file" in why["dangling.png"]
    assert all(w.startswith("not a regular file") for w in why.values())


def test_a_link_loop_among_day_folders_is_not_a_day(tmp_path: Path) -> None:
    png(tmp_path / "day1" / "a.png")
    link_loop(tmp_path / "day2")
    src = make_source(f"folder:{tmp_path}")
    assert [p.name for p in src.day_dirs()] == ["day1"]
    assert len(src.load_day(1).frames) == 1


@pytest.mark.parametrize("layout", ["top", "days"])
def test_a_folder_without_an_image_is_refused_before_any_day(tmp_path: Path, layout) -> None:
    root = tmp_path / "frames"
    where = root if layout == "top" else root / "day1"
    where.mkdir(parents=True)
    (where / "readme.txt").write_text("no frames")
    link_loop(where / "loop.png")  # named like an image, but never a file: no image either
    with pytest.raises(FrameSourceError, match="holds no image files") as e:
        make_source(f"folder:{root}")
    assert "\n" not in str(e.value)


def test_the_skipped_entries_land_in_frames_error(tmp_path: Path) -> None:
    from tiny import tiny_config

    from vlmvac.pipeline.day import Day

    png(tmp_path / "frames" / "a.png", 90, (96, 96))
    link_loop(tmp_path / "frames" / "loop.png")
    os.mkfifo(tmp_path / "frames" / "cam.png")
    cfg = tiny_config(
        tmp_path / "store",
        source=f"folder:{tmp_path / 'frames'}",
        base="scratch",
        gate_threshold=0.0,
        audit_fraction=0.0,
    )
    row = Day.run(cfg, 1)
    assert row["frames"] == 1 and row["skipped"] == 2
    got = Pool(cfg.storage).read("frames").to_pylist()
    errors = {r["frame_id"]: r["error"] for r in got if r["error"]}
    assert set(errors) == {"cam.png", "loop.png"}
    assert "symbolic links" in errors["loop.png"] and "FIFO" in errors["cam.png"]
