"""Frame sources: where a day's camera frames come from (the synthetic world by default).

`--source` specs, one module each: `world` (`world/`, the synthetic household), `folder:PATH`
(`folder.py`: image files, a folder with images at the top is one day, else its subfolders are
the days in natural name order), `video:PATH[@K]` (`video.py`: every K-th frame, default 10; the
whole video is one day), `rosbag:PATH[#TOPIC][@K]` (`rosbag.py`: a ROS 1/2 bag's camera topic,
every K-th message; a bag is one day, a folder of bags one day per bag). What a source is, and the
errors it raises, is in `base.py`. Unreadable frames are skipped and reported in
`DayFrames.skipped`, never fatal; a source that cannot give frames at all (a missing or empty
folder, a bad spec) raises FrameSourceError. A new source is one module with a class like
`VideoSource` (`usage`, `from_arg`, `spec`, `has_truth`, `load_day`) and one line in SOURCES.
"""

from __future__ import annotations

from typing import Any

from vlmvac.registry import Registry
from vlmvac.sources.base import DayFrames, FrameSource, FrameSourceError, NoFramesDecoded
from vlmvac.sources.folder import IMAGE_SUFFIXES, FolderSource, natural_key
from vlmvac.sources.rosbag import RosbagSource
from vlmvac.sources.video import VideoSource
from vlmvac.sources.world import WorldSource

__all__ = [
    "IMAGE_SUFFIXES",
    "SOURCES",
    "DayFrames",
    "FolderSource",
    "FrameSource",
    "FrameSourceError",
    "NoFramesDecoded",
    "RosbagSource",
    "VideoSource",
    "WorldSource",
    "make_source",
    "natural_key",
]


def make_source(
    spec: str,
    seed: int = 0,
    frames_per_day: int | None = None,
    image_size: int = 128,
    robot_id: str = "robot-0",
    world: str = "paper",
    look: bool = True,
) -> FrameSource:
    """The source a spec names: `world`, `folder:PATH`, `video:PATH[@K]` or `rosbag:...`;
    FrameSourceError for a bad spec, and with `look` for a frame folder that is not there or
    holds no image. The world draws `robot_id`'s home (robot-0's is the paper's) in `world`."""
    kind, _, arg = spec.partition(":")
    cls = SOURCES.get(kind)
    if cls is None:
        usages = [c.usage for c in SOURCES.values()]
        raise FrameSourceError(
            f"unknown frame source {spec!r}; use {', '.join(usages[:-1])} or {usages[-1]}"
        )
    if getattr(cls, "has_homes", False):  # real frames are the robot's own: no home to draw
        return cls.from_arg(arg, seed, frames_per_day, image_size, robot_id, world)
    if not arg:
        raise FrameSourceError(f"{kind}: needs a path, e.g. {kind}:/data/frames")
    src = cls.from_arg(arg, seed, frames_per_day, image_size)
    if look and isinstance(src, FolderSource):
        src.check_days()
    return src


# The frame sources by spec prefix (`kind:ARG`): each parses its ARG in `from_arg`.
SOURCES: Registry[Any] = Registry(
    "frame source", world=WorldSource, folder=FolderSource, video=VideoSource, rosbag=RosbagSource
)
