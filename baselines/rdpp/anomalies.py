"""RD++'s synthetic anomalies: the images its projection layer learns to map back to normal features.

``kind="simplex"`` (RD++ official, ``dataset/dataset.py`` ``MVTecDataset_train``): one rectangle per
image, height and width drawn uniformly in [10, size/8) pixels (at 256 px), at a uniform position, is
filled with ``amplitude`` (0.2) x 3-channel fractal simplex noise (6 octaves, persistence 0.6) and
*added* to the [0, 1] image (no clipping, as the official code adds it before normalisation).

``kind="draem"`` (M2AD's RD++ wrapper, ``data/anomaly_generator.py`` ``DRAEMGenerator``): a Perlin mask
(lattice 2^a x 2^b, a, b uniform in [0, 6), rotated by U(-90, 90) degrees, thresholded at 0.5) pastes an
augmented texture blended with the image (beta ~ U[0, 0.8)); with probability 0.5 the image is left
unchanged. DTD cannot be downloaded here, so the texture source is scikit-image's bundled
photographs (brick, grass, gravel, immunohistochemistry, hubble_deep_field, coffee) and procedural
fractal noise. The official augmenter applies 3 of 10 imgaug operations; we apply 3 of their 10
torchvision equivalents (gamma, brightness, sharpness, hue + saturation, solarize, posterize, invert,
autocontrast, equalize, rotation).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from functools import lru_cache

import torch
import torch.nn.functional as F
import torchvision.transforms.v2.functional as TF
from torch import Tensor, nn

from baselines.rdpp.noise import fractal_simplex3, perlin2

KINDS = ("simplex", "draem")
SKIMAGE_TEXTURES = ("brick", "grass", "gravel", "immunohistochemistry", "hubble_deep_field", "coffee")
TEXTURE_SOURCES = (*SKIMAGE_TEXTURES, "procedural")


@contextmanager
def single_thread() -> Iterator[None]:
    """Run small per-image tensor ops on one intra-op thread (restored after): on a busy 2-core machine,
    OpenMP start-up of tiny ops costs 100x their work."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


@lru_cache(maxsize=16)
def _skimage_texture(name: str) -> Tensor:
    """A bundled scikit-image photograph as a (3, H, W) float tensor in [0, 1] (no download)."""
    import skimage.data

    image = torch.from_numpy(getattr(skimage.data, name)()).float() / 255.0
    image = image.unsqueeze(0).repeat(3, 1, 1) if image.ndim == 2 else image[..., :3].permute(2, 0, 1)
    return image.contiguous()


class AnomalySynthesizer(nn.Module):
    """``forward(images) -> (augmented images, masks)``; images (B, 3, H, W) in [0, 1], masks (B, 1, H, W)."""

    def __init__(
        self,
        kind: str = "simplex",
        amplitude: float = 0.2,
        min_size: float = 10 / 256,
        max_size: float = 1 / 8,
        octaves: int = 6,
        persistence: float = 0.6,
        frequency: float = 32.0,
        textures: Sequence[str] = TEXTURE_SOURCES,
        perlin_max_exponent: int = 6,
        threshold: float = 0.5,
        max_beta: float = 0.8,
        anomaly_probability: float = 0.5,
        seed: int | None = None,
    ) -> None:
        super().__init__()
        if kind not in KINDS:
            raise ValueError(f"rdpp anomaly kind={kind!r}; expected one of {list(KINDS)}")
        unknown = [t for t in textures if t not in TEXTURE_SOURCES]
        if unknown or not textures:
            raise ValueError(
                f"rdpp anomaly textures {list(textures)}: unknown {unknown}; choose from {TEXTURE_SOURCES}"
            )
        if not 0 < min_size < max_size <= 1:
            raise ValueError(f"rdpp anomaly sizes need 0 < min_size < max_size <= 1, got {min_size}, {max_size}")
        self.kind, self.amplitude = kind, float(amplitude)
        self.min_size, self.max_size = float(min_size), float(max_size)
        self.octaves, self.persistence, self.frequency = int(octaves), float(persistence), float(frequency)
        self.textures = list(textures)
        self.perlin_max_exponent, self.threshold = int(perlin_max_exponent), float(threshold)
        self.max_beta, self.anomaly_probability = float(max_beta), float(anomaly_probability)
        self.generator = torch.Generator()
        if seed is not None:
            self.generator.manual_seed(int(seed))
        else:  # follow the global seed (Lightning's seed_everything) without touching the global stream
            self.generator.manual_seed(int(torch.randint(0, 2**62, (1,)).item()))

    def _uniform(self, low: float, high: float) -> float:
        return low + (high - low) * torch.rand((), generator=self.generator).item()

    def _randint(self, low: int, high: int) -> int:
        return int(torch.randint(low, max(high, low + 1), (), generator=self.generator).item())

    # -- simplex (RD++ official) ---------------------------------------------------------------------
    def _simplex(self, image: Tensor) -> tuple[Tensor, Tensor]:
        _, h, w = image.shape
        ph = self._randint(max(1, round(self.min_size * h)), max(2, int(self.max_size * h)))
        pw = self._randint(max(1, round(self.min_size * w)), max(2, int(self.max_size * w)))
        top, left = self._randint(1, h - ph), self._randint(1, w - pw)
        noise = fractal_simplex3((3, ph, pw), self.octaves, self.persistence, self.frequency, self.generator)
        out, mask = image.clone(), torch.zeros(1, h, w)
        out[:, top : top + ph, left : left + pw] += self.amplitude * noise.to(image)
        mask[:, top : top + ph, left : left + pw] = 1.0
        return out, mask

    # -- DRAEM-style (M2AD's wrapper) ----------------------------------------------------------------
    def _texture(self, h: int, w: int) -> Tensor:
        name = self.textures[self._randint(0, len(self.textures))]
        if name == "procedural":  # colour fractal noise drawn at 1/4 size, then upsampled
            small = fractal_simplex3(
                (3, max(1, h // 4), max(1, w // 4)), 4, 0.5, self._uniform(2.0, 16.0), self.generator
            )
            small = (small - small.amin()) / (small.amax() - small.amin() + 1e-8)
            return F.interpolate(small[None], size=(h, w), mode="bilinear", align_corners=False)[0].clamp(0, 1)
        source = _skimage_texture(name)
        size = min(source.shape[-2:])
        crop = max(16, int(size * self._uniform(0.3, 1.0)))
        top, left = self._randint(0, source.shape[-2] - crop + 1), self._randint(0, source.shape[-1] - crop + 1)
        patch = source[:, top : top + crop, left : left + crop]
        return F.interpolate(patch[None], size=(h, w), mode="bilinear", align_corners=False, antialias=True)[0]

    def _augment(self, texture: Tensor) -> Tensor:
        ops = [
            lambda t: TF.adjust_gamma(t, self._uniform(0.5, 2.0)),
            lambda t: (t * self._uniform(0.8, 1.2) + self._uniform(-30, 30) / 255).clamp(0, 1),
            lambda t: TF.adjust_sharpness(t, self._uniform(0.0, 2.0)),
            lambda t: TF.adjust_saturation(TF.adjust_hue(t, self._uniform(-50, 50) / 360), self._uniform(0.5, 1.5)),
            lambda t: TF.solarize(t, self._uniform(32, 128) / 255),
            lambda t: TF.posterize((t * 255).to(torch.uint8), self._randint(1, 8)).float() / 255,
            lambda t: TF.invert(t),
            lambda t: TF.autocontrast(t),
            lambda t: TF.equalize((t * 255).to(torch.uint8)).float() / 255,
            lambda t: TF.rotate(t, self._uniform(-45, 45)),
        ]
        order = torch.randperm(len(ops), generator=self.generator)[:3].tolist()
        for index in order:
            texture = ops[index](texture)
        return texture.clamp(0, 1)

    def _draem(self, image: Tensor) -> tuple[Tensor, Tensor]:
        _, h, w = image.shape
        if torch.rand((), generator=self.generator).item() >= self.anomaly_probability:
            return image.clone(), torch.zeros(1, h, w)
        res = (2 ** self._randint(0, self.perlin_max_exponent), 2 ** self._randint(0, self.perlin_max_exponent))
        noise = perlin2((h, w), res, self.generator)
        noise = TF.rotate(noise[None], self._uniform(-90, 90))[0]
        mask = (noise > self.threshold).float()[None]
        texture = self._augment(self._texture(h, w)).to(image)
        beta = self._uniform(0.0, self.max_beta)
        blended = (1 - beta) * texture + beta * image
        return mask * blended + (1 - mask) * image, mask

    @torch.no_grad()
    def forward(self, images: Tensor) -> tuple[Tensor, Tensor]:
        make = self._simplex if self.kind == "simplex" else self._draem
        with single_thread():
            pairs = [make(image.float().cpu()) for image in images]
        augmented = torch.stack([p[0] for p in pairs]).to(images)
        masks = torch.stack([p[1] for p in pairs]).to(images)
        return augmented, masks

    def extra_repr(self) -> str:
        return f"kind={self.kind!r}, amplitude={self.amplitude}, textures={self.textures}"
