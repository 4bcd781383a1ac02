"""Content-addressed PNG storage for frames, and a careful image-file decoder."""

from __future__ import annotations

import hashlib
import os
import stat
import struct
from pathlib import Path

import cv2
import numpy as np

from vlmvac.errors import ClearError
from vlmvac.storage import RemotePath, StoragePath, location
from vlmvac.storage.cache import atomic_write_bytes

MAX_IMAGE_PIXELS = 40_000_000  # 40 MP: an 8K frame is 33 MP; decoded RGB is 3 bytes a pixel
MAX_IMAGE_BYTES = 256 * 2**20
_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}  # JPEG frame headers


class CorruptImageError(ValueError):
    """An image file that cannot be read or decoded."""

    def __init__(self, path: str | os.PathLike, reason: str) -> None:
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"cannot decode image {self.path}: {reason}")


class ImageTooLargeError(CorruptImageError):
    """An image too big to decode, known from its header or file size before decoding."""


def image_header_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) read from a PNG, JPEG, BMP or WebP header; None when it can't tell."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR" and len(data) >= 24:
        return struct.unpack(">II", data[16:24])
    if data[:2] == b"\xff\xd8":
        return _jpeg_size(data)
    if data[:2] == b"BM" and len(data) >= 26:
        if struct.unpack("<I", data[14:18])[0] == 12:  # the old OS/2 header: 16-bit sizes
            return struct.unpack("<HH", data[18:22])
        w, h = struct.unpack("<ii", data[18:26])
        return abs(w), abs(h)  # a negative height means rows stored top-down
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP" and len(data) >= 30:
        chunk = data[12:16]
        if chunk == b"VP8 ":
            w, h = struct.unpack("<HH", data[26:30])
            return w & 0x3FFF, h & 0x3FFF
        if chunk == b"VP8L":
            bits = int.from_bytes(data[21:25], "little")
            return 1 + (bits & 0x3FFF), 1 + ((bits >> 14) & 0x3FFF)
        if chunk == b"VP8X":
            return 1 + int.from_bytes(data[24:27], "little"), 1 + int.from_bytes(
                data[27:30], "little"
            )
    return None


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    i = 2
    while i + 9 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:  # markers without a length
            i += 2
            continue
        if marker in _SOF_MARKERS:
            h, w = struct.unpack(">HH", data[i + 5 : i + 9])
            return w, h
        i += 2 + struct.unpack(">H", data[i + 2 : i + 4])[0]
    return None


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


def decode_image_bytes(
    data: bytes, path: str | os.PathLike = "<bytes>", max_pixels: int = MAX_IMAGE_PIXELS
) -> np.ndarray:
    """Decode jpg/png bytes to an RGB uint8 (H, W, 3) array, or raise CorruptImageError.

    The size in the header is checked first: an image over `max_pixels` is not decoded
    (ImageTooLargeError), so a small file cannot unpack into gigabytes.
    """
    if not data:
        raise CorruptImageError(path, "the file is empty (0 bytes)")
    size = image_header_size(data)
    if size is not None:
        w, h = size
        if w * h > max_pixels:
            raise ImageTooLargeError(
                path,
                f"{w}x{h} pixels ({w * h / 1e6:.0f} MP) is over the {max_pixels / 1e6:g} MP limit; "
                "not decoded",
            )
        if w * h == 0:
            raise CorruptImageError(path, f"the header says {w}x{h} pixels")
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None or bgr.size == 0:
        raise CorruptImageError(path, f"not a decodable image ({len(data)} bytes; corrupt?)")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def decode_image_file(path: str | os.PathLike, max_pixels: int = MAX_IMAGE_PIXELS) -> np.ndarray:
    """Read a jpg/png file as RGB uint8 (H, W, 3); raise CorruptImageError if it can't be read.

    Only regular files are read (opened non-blocking, so a FIFO never hangs), at most
    MAX_IMAGE_BYTES of them, and no image over `max_pixels` is decoded.
    """
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as e:
        raise CorruptImageError(path, f"unreadable: {e.strerror or e}") from e
    try:
        with os.fdopen(fd, "rb") as f:
            st = os.fstat(f.fileno())
            if not stat.S_ISREG(st.st_mode):
                raise CorruptImageError(
                    path, "not a regular file (a folder, FIFO, device or socket)"
                )
            if st.st_size > MAX_IMAGE_BYTES:
                raise ImageTooLargeError(
                    path, f"the file is {st.st_size} bytes, over the {MAX_IMAGE_BYTES} byte limit"
                )
            data = f.read()
    except OSError as e:
        raise CorruptImageError(path, f"unreadable: {e.strerror or e}") from e
    return decode_image_bytes(data, path, max_pixels)


class ImageStore:
    """PNG files under `root/images/ab/abcdef....png`, named by `image_sha`: stored once each.

    `root` is a folder or an fsspec URL; robots sharing a root share one copy of an image.
    """

    def __init__(self, root: str | os.PathLike | RemotePath) -> None:
        self.root = location(root)
        self.dir = self.root / "images"

    def path(self, sha: str) -> StoragePath:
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
        missing = MissingImageError(
            f"image {sha[:12]}... is not in {self.dir} (deleted?): the pool's rows name "
            "images that are gone; restore the folder, or re-run the days that stored them"
        )
        if isinstance(path, RemotePath):
            try:
                data = path.read_bytes()
            except FileNotFoundError:
                raise missing from None
            return decode_image_bytes(data, str(path))
        if not path.is_file():
            raise missing
        return decode_image_file(path)


class MissingImageError(ClearError, KeyError):
    """A pool row names an image that is not in the image store."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""
