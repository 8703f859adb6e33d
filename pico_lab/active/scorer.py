"""The trained model as a function of one camera image: (U, anomaly score, anomaly map).

Images go through exactly the data set's preprocessing (:class:`pico_lab.data.records.ImageDataset`:
uint8 RGB, area/bilinear resize to the model input size, scaled to [0, 1]), so a live render and
the PNG the data set would have written for it give the same tensor. Every image gets two uncertainties
(:attr:`Scored.uncertainties`): ``eq7``, the model's global reconstruction error (paper §3.6, Eq. 7; in
feature space, from ``model.predict``), and ``map``, the scale-free U of
:func:`~pico_lab.active.uncertainty.map_uncertainty` over the object's pixels (``foreground``, resized to the
map). ``score`` is the model's image score (``pred_score``: the defect evidence).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np
import torch

from pico_lab.active.uncertainty import map_uncertainty
from pico_lab.data.records import resize_image

AUTOCAST = ("auto", "bf16", "fp32")


@dataclass
class Scored:
    uncertainties: dict[str, float]  # eq7, map_mean, map_top, and map (the chosen reduction) -> value
    score: float
    anomaly_map: np.ndarray  # (h, w) float32 at the evaluation (mask) size

    @property
    def uncertainty(self) -> float:
        """The paper's U (Eq. 7)."""
        return self.uncertainties["eq7"]


def autocast_from_precision(precision: str | None) -> str:
    """``bf16`` when the model was trained (and its threshold fixed) under bf16 autocast, else ``fp32``."""
    return "bf16" if precision and "bf16" in str(precision) else "fp32"


class ModelScorer:
    """Scores uint8 RGB images with an ``AnomalyModule`` (eval mode, no gradients)."""

    def __init__(
        self,
        module,
        image_size: int | tuple[int, int],
        mask_size: int | tuple[int, int],
        autocast: str = "fp32",
        batch_size: int = 16,
        reduction: str = "top",
        top_fraction: float = 0.1,
    ) -> None:
        """``reduction`` / ``top_fraction``: the map U's reduction over the object's pixels (mean | top; the
        legacy ``auto`` of committed configs reads as ``top``, as in
        :func:`pico_lab.active.calibration.resolve_reduction`)."""
        if autocast not in AUTOCAST[1:]:
            raise ValueError(f"scorer autocast must be one of {AUTOCAST[1:]}, got {autocast!r}")
        self.module = module.eval()
        self.image_size = (image_size, image_size) if isinstance(image_size, int) else tuple(image_size)
        self.mask_size = (mask_size, mask_size) if isinstance(mask_size, int) else tuple(mask_size)
        self.autocast = autocast
        self.batch_size = int(batch_size)
        if reduction not in ("auto", "mean", "top"):
            raise ValueError(f"active.uncertainty.reduction={reduction!r}; expected auto, mean or top")
        self.reduction, self.top_fraction = ("top" if reduction == "auto" else reduction), float(top_fraction)
        map_uncertainty(torch.zeros(1, 1, 2, 2), None, "top", top_fraction)  # a bad top_fraction fails here
        self.calls = 0  # images scored

    def prepare(self, image: np.ndarray) -> torch.Tensor:
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"the scorer expects (H, W, 3) uint8 RGB images, got {image.shape} {image.dtype}")
        resized = resize_image(np.ascontiguousarray(image), self.image_size)
        chw = np.ascontiguousarray(resized.transpose(2, 0, 1), dtype=np.float32)
        return torch.from_numpy(chw * np.float32(1 / 255))

    def _foreground(self, mask: np.ndarray | None, shape: tuple[int, int]) -> torch.Tensor:
        if mask is None:
            return torch.ones(shape, dtype=torch.bool)
        resized = resize_image(np.ascontiguousarray(mask.astype(np.uint8) * 255)[..., None], shape)
        return torch.from_numpy(np.asarray(resized).reshape(shape) > 127)

    def score(
        self,
        images: list[np.ndarray],
        categories: list[str] | None = None,
        foregrounds: list[np.ndarray | None] | None = None,
    ) -> list[Scored]:
        """Score ``images``; ``categories`` (one class name per image) for models that need it (PatchCore's
        per-class memory banks); ``foregrounds`` ((H, W) bool object masks, or None: every pixel) for the map U."""
        if categories is not None and len(categories) != len(images):
            raise ValueError(f"scorer: {len(categories)} categories for {len(images)} images")
        if foregrounds is not None and len(foregrounds) != len(images):
            raise ValueError(f"scorer: {len(foregrounds)} foreground masks for {len(images)} images")
        out: list[Scored] = []
        for start in range(0, len(images), self.batch_size):
            chunk = images[start : start + self.batch_size]
            batch = {
                "image": torch.stack([self.prepare(i) for i in chunk]),
                "mask": torch.zeros(len(chunk), 1, *self.mask_size),
            }
            if categories is not None:
                batch["category"] = list(categories[start : start + self.batch_size])
            cast = torch.autocast("cpu", dtype=torch.bfloat16) if self.autocast == "bf16" else contextlib.nullcontext()
            with torch.no_grad(), cast:
                result = self.module.model.predict(batch)
            maps = result["anomaly_map"].float()
            u, s = result["uncertainty"].float(), result["pred_score"].float()
            masks = (foregrounds or [None] * len(images))[start : start + self.batch_size]
            foreground = torch.stack([self._foreground(m, tuple(maps.shape[-2:])) for m in masks])
            mapped = {r: map_uncertainty(maps, foreground, r, self.top_fraction) for r in ("mean", "top")}
            for k in range(len(chunk)):
                uncertainties = {"eq7": float(u[k]), "map_mean": float(mapped["mean"][k]),
                                 "map_top": float(mapped["top"][k])}
                uncertainties["map"] = uncertainties[f"map_{self.reduction}"]
                out.append(Scored(uncertainties, float(s[k]), maps[k, 0].numpy().astype(np.float32)))
            self.calls += len(chunk)
        return out

    def __call__(self, image: np.ndarray, category: str | None = None, foreground: np.ndarray | None = None) -> Scored:
        return self.score([image], None if category is None else [category], [foreground])[0]
