"""RosbagSource: camera frames from tiny ROS 2 (and ROS 1) bags written on the fly."""

import sqlite3
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from vlmvac.sources import RosbagSource, make_source  # noqa: E402

TS = get_typestore(Stores.ROS2_HUMBLE)
IMAGE, COMPRESSED = "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"
RAW, PNG_TOPIC = "/oakd/rgb/preview/image_raw", "/oakd/rgb/preview/image_raw/compressed"
RGB = (200, 100, 30)  # asymmetric, so a channel swap shows
H, W = 4, 5


def _header(stamp: int):
    time = TS.types["builtin_interfaces/msg/Time"](stamp // 10**9, stamp % 10**9)
    return TS.types["std_msgs/msg/Header"](time, "oakd")


def _image(stamp: int, encoding: str, pixel: tuple, pad: int = 0):
    channels = len(pixel)
    rows = np.zeros((H, W * channels + pad), np.uint8)
    rows[:, : W * channels] = np.tile(np.array(pixel, np.uint8), W)
    msg = TS.types[IMAGE](_header(stamp), H, W, encoding, 0, W * channels + pad, rows.reshape(-1))
    return TS.serialize_cdr(msg, IMAGE)


def _compressed(stamp: int, data: bytes):
    msg = TS.types[COMPRESSED](_header(stamp), "png", np.frombuffer(data, np.uint8))
    return TS.serialize_cdr(msg, COMPRESSED)


def _png() -> bytes:
    ok, buf = cv2.imencode(".png", np.full((H, W, 3), RGB[::-1], np.uint8))  # cv2 wants BGR
    assert ok
    return buf.tobytes()


# (timestamp, encoding, pixel bytes as stored in the message, extra row padding)
RAW_MSGS = [
    (1_000, "rgb8", RGB, 0),
    (2_000, "bgr8", RGB[::-1], 0),
    (3_000, "16UC1", (1, 2), 0),  # depth: refused, skipped
    (4_000, "mono8", (77,), 0),
    (5_000, "bgra8", (*RGB[::-1], 255), 3),  # padded rows (step > width * 4)
]


def _write_bag(path: Path, storage: StoragePlugin = StoragePlugin.SQLITE3) -> Path:
    """A bag with a status topic, a raw Image topic and a CompressedImage topic (1 PNG, 1 junk)."""
    with Writer(path, version=9, storage_plugin=storage) as w:
        status = w.add_connection("/a_status", "std_msgs/msg/String", typestore=TS)
        raw = w.add_connection(RAW, IMAGE, typestore=TS)
        comp = w.add_connection(PNG_TOPIC, COMPRESSED, typestore=TS)
        string = TS.types["std_msgs/msg/String"]("ok")
        w.write(status, 500, TS.serialize_cdr(string, "std_msgs/msg/String"))
        for stamp, encoding, pixel, pad in RAW_MSGS:
            w.write(raw, stamp, _image(stamp, encoding, pixel, pad))
        w.write(comp, 1_500, _compressed(1_500, _png()))
        w.write(comp, 2_500, _compressed(2_500, b"\x89PNG definitely not"))
    return path


@pytest.fixture
def bag(tmp_path) -> Path:
    return _write_bag(tmp_path / "run1")


def test_raw_topic_auto_picked_ids_colours_and_skips(bag):
    src = make_source(f"rosbag:{bag}")
    assert isinstance(src, RosbagSource) and not src.has_truth
    day = src.load_day(1)
    assert [f.frame_id for f in day.frames] == ["run1-1000", "run1-2000", "run1-4000", "run1-5000"]
    rgb, bgr, mono, bgra = (f.image for f in day.frames)
    for img in (rgb, bgr, bgra):
        assert img.shape == (H, W, 3) and img.dtype == np.uint8
        assert (img == np.array(RGB, np.uint8)).all(), img[0, 0]
    assert (mono == 77).all() and mono.shape == (H, W, 3)
    assert all(f.day == 1 and f.truth is None for f in day.frames)
    assert [name for name, _ in day.skipped] == ["run1-3000"]
    assert "16UC1" in day.skipped[0][1] and "rgb8" in day.skipped[0][1]


def test_compressed_topic_png_decoded_and_corrupt_payload_skipped(bag):
    day = make_source(f"rosbag:{bag}#{PNG_TOPIC}").load_day(1)
    assert [f.frame_id for f in day.frames] == ["run1-1500"]
    assert (day.frames[0].image == np.array(RGB, np.uint8)).all()
    assert [name for name, _ in day.skipped] == ["run1-2500"]
    assert "not a decodable image" in day.skipped[0][1]


def test_every_kth_message_and_spec_round_trip(bag):
    src = make_source(f"rosbag:{bag}#{RAW}@2")
    assert (src.topic, src.every) == (RAW, 2)
    day = src.load_day(1)
    assert [f.frame_id for f in day.frames] == ["run1-1000", "run1-5000"]
    assert [name for name, _ in day.skipped] == ["run1-3000"]  # only sampled messages are decoded
    again = make_source(src.spec)
    assert (again.path, again.topic, again.every) == (bag, RAW, 2)
    no_slash = make_source(f"rosbag:{bag}#{PNG_TOPIC.lstrip('/')}@1").load_day(1)
    assert [f.frame_id for f in no_slash.frames] == ["run1-1500"]


def test_missing_topic_non_image_topic_and_missing_path_are_clear_errors(bag, tmp_path):
    with pytest.raises(ValueError, match="no topic /nope.*image topics: /oakd") as e:
        make_source(f"rosbag:{bag}#/nope").load_day(1)
    assert PNG_TOPIC in str(e.value) and "/a_status" not in str(e.value)
    with pytest.raises(ValueError, match="std_msgs/msg/String, not an image topic"):
        make_source(f"rosbag:{bag}#/a_status").load_day(1)
    with pytest.raises(ValueError, match="no day 2"):
        make_source(f"rosbag:{bag}").load_day(2)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        make_source(f"rosbag:{tmp_path / 'absent'}").load_day(1)
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="holds no ROS bag"):
        make_source(f"rosbag:{tmp_path / 'empty'}").load_day(1)
    with pytest.raises(ValueError, match=">= 1"):
        make_source(f"rosbag:{bag}@0")


def test_no_image_topic_lists_all_topics(tmp_path):
    with Writer(tmp_path / "odom_only", version=9) as w:
        conn = w.add_connection("/status", "std_msgs/msg/String", typestore=TS)
        string = TS.types["std_msgs/msg/String"]("x")
        w.write(conn, 1, TS.serialize_cdr(string, "std_msgs/msg/String"))
    with pytest.raises(ValueError, match=r"no sensor_msgs.*/status \(std_msgs/msg/String\)"):
        make_source(f"rosbag:{tmp_path / 'odom_only'}").load_day(1)


def test_bag_without_message_definitions_uses_default_typestore(bag):
    """Humble's recorder stores no message definitions; the Humble typestore fills in."""
    with sqlite3.connect(bag / "run1.db3") as db:
        db.execute("DELETE FROM message_definitions")
    db.close()
    day = make_source(f"rosbag:{bag}").load_day(1)
    assert [f.frame_id for f in day.frames] == ["run1-1000", "run1-2000", "run1-4000", "run1-5000"]


def test_folder_of_bags_is_one_day_per_bag_in_name_order(tmp_path):
    _write_bag(tmp_path / "bags" / "b_second", StoragePlugin.MCAP)
    _write_bag(tmp_path / "bags" / "a_first")
    src = make_source(f"rosbag:{tmp_path / 'bags'}@4")
    assert [f.frame_id for f in src.load_day(1).frames] == ["a_first-1000", "a_first-5000"]
    day2 = src.load_day(2)
    assert [f.frame_id for f in day2.frames] == ["b_second-1000", "b_second-5000"]
    assert all(f.day == 2 for f in day2.frames)
    with pytest.raises(ValueError, match="2 bag"):
        src.load_day(3)


def test_ros1_bag(tmp_path):
    noetic = get_typestore(Stores.ROS1_NOETIC)  # ROS 1 headers carry a seq field
    header = noetic.types["std_msgs/msg/Header"]
    stamp_type = noetic.types["builtin_interfaces/msg/Time"]
    path = tmp_path / "old.bag"
    with Writer1(path) as w:
        conn = w.add_connection(RAW, IMAGE, typestore=noetic)
        for seq, (stamp, encoding, pixel, _) in enumerate(RAW_MSGS[:2]):
            data = np.tile(np.array(pixel, np.uint8), H * W)
            hdr = header(seq, stamp_type(0, stamp), "oakd")
            msg = noetic.types[IMAGE](hdr, H, W, encoding, 0, W * 3, data)
            w.write(conn, stamp, noetic.serialize_ros1(msg, IMAGE))
    day = make_source(f"rosbag:{path}").load_day(1)
    assert [f.frame_id for f in day.frames] == ["old-1000", "old-2000"], day.skipped
    assert all((f.image == np.array(RGB, np.uint8)).all() for f in day.frames)
