"""Content-addressed PNG storage for frames, and a careful image-file decoder."""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np


class CorruptImageError(ValueError):
    """An image file that cannot be read or decoded."""

    def __init__(self, path: str | os.PathLike, reason: str) -> None:
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"cannot decode image {self.path}: {reason}")


def image_sha(image: np.ndarray) -> str:
    """The sha256 of an image's shape, dtype and raw pixel bytes (its content address)."""
    image = np.ascontiguousarray(image)
    h = hashlib.sha256(f"{image.shape}|{image.dtype.str}|".encode())
    h.update(memoryview(image).cast("B"))
    return h.hexdigest()


def _check_rgb(image: np.ndarray) -> None:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        raise ValueError(f"expected a uint8 numpy image, got {getattr(image, 'dtype', image)!r}")
    if image.ndim != 3 or image.shape[2] != 3 or 0 in image.shape:
        raise ValueError(f"expected an (H, W, 3) RGB image, got shape {image.shape}")


def decode_image_bytes(data: bytes, path: str | os.PathLike = "<bytes>") -> np.ndarray:
    """Decode jpg/png bytes to an RGB uint8 (H, W, 3) array, or raise CorruptImageError."""
    if not data:
        raise CorruptImageError(path, "the file is empty (0 bytes)")
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None or bgr.size == 0:
        raise CorruptImageError(path, f"not a decodable image ({len(data)} bytes; corrupt?)")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def decode_image_file(path: str | os.PathLike) -> np.ndarray:
    """Read a jpg/png file as RGB uint8 (H, W, 3); raise CorruptImageError if it can't be read."""
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise CorruptImageError(path, f"unreadable: {e.strerror or e}") from e
    return decode_image_bytes(data, path)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write `data` to `path` via a temp file in the same dir, fsync and os.replace."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class ImageStore:
    """PNG files under `root/images/ab/abcdef....png`, named by `image_sha`: stored once each."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        self.dir = self.root / "images"

    def path(self, sha: str) -> Path:
        """Where the image with this sha lives (whether or not it exists)."""
        if len(sha) < 3 or not all(c in "0123456789abcdef" for c in sha):
            raise ValueError(f"not an image sha: {sha!r}")
        return self.dir / sha[:2] / f"{sha}.png"

    def exists(self, sha: str) -> bool:
        """Whether the image is stored."""
        return self.path(sha).is_file()

    def put(self, image: np.ndarray) -> str:
        """Store an RGB uint8 image (unless already present) and return its sha."""
        _check_rgb(image)
        sha = image_sha(image)
        path = self.path(sha)
        if not path.is_file():
            ok, buf = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            if not ok:
                raise ValueError(f"PNG encoding failed for image of shape {image.shape}")
            atomic_write_bytes(path, buf.tobytes())
        return sha

    def get(self, sha: str) -> np.ndarray:
        """The stored image as RGB uint8 (H, W, 3); KeyError when it is not stored."""
        path = self.path(sha)
        if not path.is_file():
            raise KeyError(f"image {sha} is not in {self.dir}")
        return decode_image_file(path)
