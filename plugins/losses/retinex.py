"""Retinex losses of Stage I (paper §3.2, inspired by DI-Retinex, Sun et al. 2024).

Image formation: I = clip(Q(R ⊙ L)), Q = 8-bit quantisation (straight-through gradient), clip to
[0, 1]. With R = clamp(I ⊘ (L + eps), 0, 1):
- reconstruction: |clip(Q(R ⊙ L)) - I| on pixels that are not saturated (I < sat) — a saturated
  pixel carries no reflectance information, so it constrains nothing;
- smoothness: total variation of L (illumination is smooth; texture belongs to R);
- exposure: (mean R - target)^2 per image, which fixes the scale ambiguity of R ⊙ L;
- agreement: |R_a - R_b| between aligned illumination pairs (same object and view), on pixels
  unsaturated in both.
"""

from __future__ import annotations

import torch
from torch import Tensor

from pico_lab.data.batch_pairs import illumination_pairs
from pico_lab.models.base import WeightedLoss
from pico_lab.registry import register


def quantize_8bit(x: Tensor) -> Tensor:
    """round(255 x) / 255 with a straight-through gradient."""
    return x + (torch.round(x * 255.0) / 255.0 - x).detach()


def render(reflectance: Tensor, illumination: Tensor) -> Tensor:
    """The forward model: clip(Q(R ⊙ L)) to [0, 1]."""
    return quantize_8bit(reflectance * illumination).clamp(0.0, 1.0)


def total_variation(x: Tensor) -> Tensor:
    return (x[..., 1:, :] - x[..., :-1, :]).abs().mean() + (x[..., :, 1:] - x[..., :, :-1]).abs().mean()


def retinex_terms(
    image: Tensor,
    illumination: Tensor,
    reflectance: Tensor,
    batch: dict | None,
    saturation: float = 0.98,
    target_mean: float = 0.5,
) -> dict[str, Tensor]:
    valid = (image < saturation).float()
    reconstruction = ((render(reflectance, illumination) - image).abs() * valid).sum() / valid.sum().clamp_min(1)
    terms = {
        "reconstruction": reconstruction,
        "smoothness": total_variation(illumination),
        "exposure": (reflectance.mean(dim=(1, 2, 3)) - target_mean).pow(2).mean(),
    }
    if batch is not None:
        a, b = illumination_pairs(batch)
        if len(a):
            both = valid[a] * valid[b]
            diff = (reflectance[a] - reflectance[b]).abs() * both
            terms["agreement"] = diff.sum() / both.sum().clamp_min(1)
    return terms


@register("loss", "retinex")
class RetinexLoss(WeightedLoss):
    """Weighted sum of the Stage I terms; reads ``outputs['image']``, ``['illumination']``, ``['x_norm']``."""

    def __init__(
        self,
        weight: float = 1.0,
        reconstruction: float = 1.0,
        smoothness: float = 0.1,
        exposure: float = 0.1,
        agreement: float = 1.0,
        saturation: float = 0.98,
        target_mean: float = 0.5,
    ) -> None:
        super().__init__(weight)
        self.weights = {
            "reconstruction": reconstruction,
            "smoothness": smoothness,
            "exposure": exposure,
            "agreement": agreement,
        }
        self.saturation, self.target_mean = saturation, target_mean

    def terms(self, image: Tensor, illumination: Tensor, reflectance: Tensor, batch: dict | None) -> dict[str, Tensor]:
        return retinex_terms(image, illumination, reflectance, batch, self.saturation, self.target_mean)

    def combine(self, terms: dict[str, Tensor]) -> Tensor:
        return sum(self.weights[name] * value for name, value in terms.items())

    def forward(self, outputs: dict, batch: dict, step: int) -> Tensor:
        if "illumination" not in outputs:
            raise KeyError(
                "loss 'retinex' needs a photometric stage that predicts an illumination field "
                "(stage/photometric=retinex)"
            )
        return self.combine(self.terms(outputs["image"], outputs["illumination"], outputs["x_norm"], batch))
