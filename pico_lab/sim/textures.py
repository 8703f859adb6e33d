"""Per-object surface textures: photographs shipped with scikit-image plus procedural noise.

``skimage.data`` ships ``brick``, ``grass`` and ``gravel`` (512x512 grey photographs) inside the
wheel, so nothing is downloaded. A texture is a MuJoCo cube map (six square faces stacked
vertically, ``height = 6 * size``) so boxes, cylinders and spheres are all mapped without
stretching. Each object gets its own crops, tint and noise: per-object normal variation.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

PHOTOS = ("brick", "grass", "gravel")


@cache
def photo(name: str) -> np.ndarray:
    """A scikit-image photograph as float32 in [0, 1], zero mean-free (grey)."""
    import skimage.data

    if name not in PHOTOS:
        raise KeyError(f"unknown texture photo {name!r}; known: {', '.join(PHOTOS)}")
    image = getattr(skimage.data, name)().astype(np.float32) / 255.0
    return image


def value_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Smooth value noise in [0, 1]: a random ``cells x cells`` grid, bicubic-upsampled."""
    import cv2

    grid = rng.random((cells + 1, cells + 1)).astype(np.float32)
    return np.clip(cv2.resize(grid, (size, size), interpolation=cv2.INTER_CUBIC), 0.0, 1.0)


@dataclass(frozen=True)
class TextureStyle:
    """How a class's body texture looks: which photo, how strong it and the noise are, the scale."""

    photo: str | None = None
    photo_strength: float = 0.5
    noise_strength: float = 0.15
    noise_cells: int = 6
    crop_min: int = 96
    crop_max: int = 256


def make_cube_texture(
    rng: np.random.Generator, style: TextureStyle, tint: np.ndarray, size: int = 128
) -> np.ndarray:
    """A ``(6 * size, size, 3)`` uint8 cube map: ``tint * (1 + photo detail + noise)``, clipped."""
    import cv2

    faces = []
    for _ in range(6):
        detail = np.zeros((size, size), np.float32)
        if style.photo is not None:
            source = photo(style.photo)
            crop = int(rng.integers(style.crop_min, style.crop_max + 1))
            y0, x0 = rng.integers(0, source.shape[0] - crop, size=2)
            patch = cv2.resize(source[y0 : y0 + crop, x0 : x0 + crop], (size, size), interpolation=cv2.INTER_AREA)
            patch = np.rot90(patch, int(rng.integers(0, 4)))
            detail += style.photo_strength * (patch - patch.mean()) / (patch.std() + 1e-6) * 0.35
        noise = value_noise(rng, size, style.noise_cells)
        detail += style.noise_strength * (noise - 0.5) * 2.0
        face = np.asarray(tint, np.float32)[None, None, :] * (1.0 + detail[..., None])
        faces.append(face)
    cube = np.concatenate(faces, axis=0)
    return (np.clip(cube, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
