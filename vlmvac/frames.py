"""Frame sources: where a day's camera frames come from (the synthetic world by default).

`--source` specs: `world`, `folder:PATH` (image files; subfolders are days in name order, or the
folder is one day), `video:PATH[@K]` (every K-th frame, default 10; the whole video is one day).
Unreadable files are skipped and reported in `DayFrames.skipped`, never fatal.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from vlmvac.types import Frame

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp")


@dataclass
class DayFrames:
    """The readable frames of a day and the (name, reason) of every frame that was skipped."""

    frames: list[Frame]
    skipped: list[tuple[str, str]] = field(default_factory=list)


class FrameSource(Protocol):
    """Yields the frames of one operating day."""

    spec: str
    has_truth: bool

    def load_day(self, day: int) -> DayFrames: ...


@dataclass
class WorldSource:
    """The embedded synthetic household: the paper's 9-day room schedule, fully seeded."""

    seed: int = 0
    frames_per_day: int | None = None
    image_size: int = 128
    spec: str = "world"
    has_truth: bool = True

    def load_day(self, day: int) -> DayFrames:
        from vlmvac.world import make_day

        return DayFrames(make_day(self.seed, day, self.frames_per_day, self.image_size))


@dataclass
class FolderSource:
    """A folder of jpg/png frames: each subfolder is a day (in name order), or the folder is day 1."""

    root: Path
    has_truth: bool = False

    @property
    def spec(self) -> str:
        return f"folder:{self.root}"

    def day_dirs(self) -> list[Path]:
        """The folders that hold each day's frames, day 1 first."""
        if not self.root.is_dir():
            raise FileNotFoundError(f"frame folder {self.root} does not exist")
        subs = sorted(p for p in self.root.iterdir() if p.is_dir())
        return subs or [self.root]

    def load_day(self, day: int) -> DayFrames:
        from vlmvac.pool.images import CorruptImageError, decode_image_file

        dirs = self.day_dirs()
        if not 1 <= day <= len(dirs):
            raise ValueError(f"{self.spec} holds {len(dirs)} day(s); there is no day {day}")
        out = DayFrames([])
        for path in sorted(
            p for p in dirs[day - 1].iterdir() if p.suffix.lower() in IMAGE_SUFFIXES
        ):
            name = path.relative_to(self.root).as_posix()
            try:
                image = decode_image_file(path)
            except CorruptImageError as e:
                out.skipped.append((name, str(e)))
                continue
            out.frames.append(Frame(frame_id=name, image=image, day=day))
        return out


@dataclass
class VideoSource:
    """A video file sampled every `every`-th frame; the whole video is day 1."""

    path: Path
    every: int = 10
    has_truth: bool = False

    @property
    def spec(self) -> str:
        return f"video:{self.path}@{self.every}"

    def load_day(self, day: int) -> DayFrames:
        import cv2

        if day != 1:
            raise ValueError(f"{self.spec} is one day; there is no day {day}")
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise FileNotFoundError(
                f"cannot open video {self.path} (missing file or unsupported codec)"
            )
        out, i = DayFrames([]), 0
        try:
            while True:
                ok, bgr = cap.read()
                if not ok:
                    break
                if i % self.every == 0:
                    out.frames.append(
                        Frame(
                            f"{self.path.stem}-{i:06d}", cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), day
                        )
                    )
                i += 1
        finally:
            cap.release()
        if not out.frames:
            raise ValueError(f"video {self.path} has no readable frames")
        return out


def make_source(
    spec: str, seed: int = 0, frames_per_day: int | None = None, image_size: int = 128
) -> FrameSource:
    """A frame source from its spec: `world`, `folder:PATH` or `video:PATH[@K]`."""
    kind, _, arg = spec.partition(":")
    if kind == "world":
        return WorldSource(seed, frames_per_day, image_size)
    if kind == "folder" and arg:
        return FolderSource(Path(arg))
    if kind == "video" and arg:
        path, _, every = arg.rpartition("@") if "@" in arg else (arg, "", "")
        return VideoSource(Path(path), int(every) if every else 10)
    raise ValueError(f"unknown frame source {spec!r}; use world, folder:PATH or video:PATH[@K]")
