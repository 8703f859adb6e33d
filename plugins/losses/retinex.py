"""Retinex losses of Stage I (paper §3.2, inspired by DI-Retinex, Sun et al. 2024).

Image formation: I = clip(Q(R ⊙ L)), Q = 8-bit quantisation (straight-through gradient), clip to
[0, 1]. With R = clamp(I ⊘ L, 0, 1) and L's scale fixed by the stage
(:class:`plugins.stages.retinex.RetinexStage`):
- reconstruction: |clip(Q(R ⊙ L)) - I| on pixels that are not saturated (I < sat) — a saturated
  pixel carries no reflectance information, so it constrains nothing;
- smoothness: total variation of L (illumination is smooth; texture belongs to R);
- agreement: |R_a - R_b| between aligned illumination pairs (same object and view), on pixels
  unsaturated in both, with R = I ⊘ L before clamping (a clamped R = 1 in both images would
  "agree" for free). It needs L's scale fixed (the stage does it): with a free scale, |R_a - R_b|
  is minimised by R -> 0 (L -> inf), a collapse that left R at mean 0.035 (near-black encoder
  inputs) in the first reference runs.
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
    image: Tensor, illumination: Tensor, reflectance: Tensor, batch: dict | None, saturation: float = 0.98
) -> dict[str, Tensor]:
    valid = (image < saturation).float()
    reconstruction = ((render(reflectance, illumination) - image).abs() * valid).sum() / valid.sum().clamp_min(1)
    terms = {"reconstruction": reconstruction, "smoothness": total_variation(illumination)}
    if batch is not None:
        a, b = illumination_pairs(batch)
        if len(a):
            both = valid[a] * valid[b]
            ratio = image / illumination  # R before clamping
            terms["agreement"] = ((ratio[a] - ratio[b]).abs() * both).sum() / both.sum().clamp_min(1)
    return terms


@register("loss", "retinex")
class RetinexLoss(WeightedLoss):
    """Weighted sum of the Stage I terms; reads ``outputs['image']``, ``['illumination']``, ``['x_norm']``."""

    def __init__(
        self,
        weight: float = 1.0,
        reconstruction: float = 1.0,
        smoothness: float = 0.1,
        agreement: float = 1.0,
        saturation: float = 0.98,
    ) -> None:
        super().__init__(weight)
        self.weights = {"reconstruction": reconstruction, "smoothness": smoothness, "agreement": agreement}
        self.saturation = saturation

    def terms(self, image: Tensor, illumination: Tensor, reflectance: Tensor, batch: dict | None) -> dict[str, Tensor]:
        return retinex_terms(image, illumination, reflectance, batch, self.saturation)

    def combine(self, terms: dict[str, Tensor]) -> Tensor:
        return sum(self.weights[name] * value for name, value in terms.items())

    def forward(self, outputs: dict, batch: dict, step: int) -> Tensor:
        if "illumination" not in outputs:
            raise KeyError(
                "loss 'retinex' needs a photometric stage that predicts an illumination field "
                "(stage/photometric=retinex)"
            )
        return self.combine(self.terms(outputs["image"], outputs["illumination"], outputs["x_norm"], batch))
