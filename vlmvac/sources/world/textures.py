"""Texture primitives shared by every world's floors: noise fields, baking, posing, cutting a view.

A floor is a builder `(rng, size) -> float RGB texture`; `bake_texture` seeds and caches it once per
world stream, `pose_texture` pre-warps it into small rotations and scales, `cut_view` takes one
frame's view of it. `Floors` is one world's set of them, with those steps cached.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from functools import lru_cache

import cv2
import numpy as np

Builder = Callable[[np.random.Generator, int], np.ndarray]

# Each room's base texture comes from a fixed seed: the house's floors are the same in every world.
TEXTURE_SEED = 20250519


def smooth_noise(rng: np.random.Generator, size: int, sigma: float) -> np.ndarray:
    """Gaussian-blurred white noise, rescaled to zero mean and unit std."""
    n = rng.standard_normal((size, size), dtype=np.float32)
    n = cv2.GaussianBlur(n, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
    return (n - n.mean()) / (n.std() + 1e-6)


def streak_noise(rng: np.random.Generator, size: int, sx: float, sy: float) -> np.ndarray:
    """Anisotropic noise stretched along x (wood fibres), zero mean and unit std."""
    n = rng.standard_normal((size, size), dtype=np.float32)
    n = cv2.GaussianBlur(n, (0, 0), sigmaX=sx, sigmaY=sy, borderType=cv2.BORDER_REFLECT)
    return (n - n.mean()) / (n.std() + 1e-6)


def fibre_noise(rng: np.random.Generator, size: int, k: int = 3) -> np.ndarray:
    """Woven-fibre noise: short horizontal and vertical streaks, roughly unit std."""
    h = cv2.blur(rng.standard_normal((size, size), dtype=np.float32), (k, 1))
    v = cv2.blur(rng.standard_normal((size, size), dtype=np.float32), (1, k))
    return (h + v) * (0.5 * k**0.5)


def tile_grid(size: int, pitch: float, stagger: bool) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel tile id and distance (px) to the nearest grout line for a square-ish tile grid."""
    ys, xs = np.mgrid[0:size, 0:size].astype(np.float32)
    row = np.floor(ys / pitch)
    xs = xs + (row % 2) * pitch * 0.5 if stagger else xs
    col = np.floor(xs / pitch)
    fy, fx = ys / pitch - row, xs / pitch - col
    edge = np.minimum(np.minimum(fy, 1 - fy), np.minimum(fx, 1 - fx)) * pitch
    return (row * 1000 + col).astype(np.int64), edge


def tile_offsets(rng: np.random.Generator, ids: np.ndarray, spread: np.ndarray) -> np.ndarray:
    """A random (3,) colour offset per tile id, scaled by `spread`, as an (H, W, 3) map."""
    uniq, inv = np.unique(ids, return_inverse=True)
    offsets = rng.uniform(-1, 1, (len(uniq), 1)) * spread + rng.uniform(-3, 3, (len(uniq), 3))
    return offsets[inv.reshape(ids.shape)].astype(np.float32)


def bake_texture(builder, stream: int, image_size: int) -> np.ndarray:
    """A builder's float texture of side 2*image_size as read-only uint8, seeded by its stream."""
    rng = np.random.default_rng([TEXTURE_SEED, stream, image_size])
    tex = np.clip(builder(rng, 2 * image_size), 0, 255).round().astype(np.uint8)
    tex.setflags(write=False)
    return tex


# Rotations (degrees) and scales of the pre-warped texture variants a view is cut from.
_POSES = tuple((a, 1.0 + 0.12 * np.sin(1.7 * k)) for k, a in enumerate(np.linspace(-10, 10, 11)))


def pose_texture(tex: np.ndarray, image_size: int) -> tuple[np.ndarray, ...]:
    """A (2s, 2s) texture rotated/scaled into each pose, cropped to (1.5 s, 1.5 s): views are slices."""
    c, side = float(image_size), int(1.5 * image_size)
    out = []
    for angle, scale in _POSES:
        m = cv2.getRotationMatrix2D((c, c), float(angle), float(scale))
        m[:, 2] += side / 2 - c
        warped = cv2.warpAffine(
            tex, m, (side, side), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
        )
        warped.setflags(write=False)
        out.append(warped)
    return tuple(out)


def cut_view(
    rng: np.random.Generator, posed: tuple[np.ndarray, ...], image_size: int
) -> np.ndarray:
    """A float32 view cut from posed textures: a random pose, offset and flips."""
    s = image_size
    posed = posed[int(rng.integers(len(posed)))]
    ox, oy = rng.integers(0, posed.shape[0] - s + 1, 2)
    view = posed[oy : oy + s, ox : ox + s]
    if rng.random() < 0.5:
        view = view[:, ::-1]
    if rng.random() < 0.5:
        view = view[::-1]
    return view.astype(np.float32)


class Floors:
    """A world's floors: the builder of each, its texture baked from stream `stream` + the floor's
    index among `builders`, posed and cut into camera views, all cached.

    `base`'s floors come first among `names` and are drawn by `base` (the large world's rooms
    include the paper's); `noun` names a floor in the unknown-floor error.
    """

    def __init__(
        self,
        builders: Mapping[str, Builder],
        stream: int,
        noun: str = "floor",
        base: Floors | None = None,
    ) -> None:
        self._builders, self._stream, self._noun, self._base = dict(builders), stream, noun, base
        self.names = (*(() if base is None else base.names), *builders)
        self.texture = lru_cache(maxsize=32)(self._texture)
        self._posed = lru_cache(maxsize=32)(self._pose)

    def _drawer(self, floor: str) -> Floors:
        """The Floors that draws `floor`: this one, or its base."""
        if self._base is not None and floor in self._base.names:
            return self._base
        if floor not in self._builders:
            raise ValueError(f"unknown {self._noun} {floor!r}; choose from {', '.join(self.names)}")
        return self

    def _texture(self, floor: str, image_size: int) -> np.ndarray:
        """The floor's base texture as uint8 (2*image_size, 2*image_size, 3), read-only."""
        owner = self._drawer(floor)
        if owner is not self:
            return owner.texture(floor, image_size)
        stream = self._stream + list(self._builders).index(floor)
        return bake_texture(self._builders[floor], stream, image_size)

    def _pose(self, floor: str, image_size: int) -> tuple[np.ndarray, ...]:
        return pose_texture(self.texture(floor, image_size), image_size)

    def view(self, rng: np.random.Generator, floor: str, image_size: int) -> np.ndarray:
        """A float32 camera view of the floor: one of 11 small poses, a random offset, flips."""
        owner = self._drawer(floor)
        return cut_view(rng, owner._posed(floor, image_size), image_size)
