"""RD++'s losses (Tien et al., CVPR 2023, §3.3-3.4; official ``utils/utils_train.py`` and ``main.py``).

Total = ``rdpp_cosine`` (weight 1) + ``rdpp_projection`` (weight 0.2), with

- ``rdpp_cosine``: reverse-distillation loss sum_levels mean_b [1 - cos(flatten(T_l), flatten(S_l))],
  teacher T on the clean image, student S decoded from the projected clean features.
- ``rdpp_projection``: (SSOT + 0.01 * reconstruction + 0.1 * contrast) / 1.11 where, per level,
  SSOT = Sinkhorn divergence (geomloss ``SamplesLoss("sinkhorn", p=2, blur=0.05, scaling=0.95,
  diameter=1e7)``) between the batch of softmax-normalised, flattened projected normal features and
  the same batch shuffled (self-supervised optimal transport: compact normal features);
  reconstruction = mean over pixels of 1 - cos over channels between projected noisy and projected
  normal features; contrast = CosineEmbeddingLoss(margin 0.5, target -1) between flattened teacher
  features of the noisy image and projected normal features (pushes them apart).

Both run in float32 with autocast off (Sinkhorn on softmax outputs of ~1e5 entries is not bf16-safe).
"""

from __future__ import annotations

import geomloss
import torch
import torch.nn.functional as F
from torch import Tensor

from pico_lab.models.base import WeightedLoss
from pico_lab.registry import register


def half_squared_distances(x: Tensor, y: Tensor) -> Tensor:
    """|x_i - y_j|^2 / 2 for (B, N, D) x (B, M, D) point clouds via one matmul (geomloss's p=2 cost)."""
    xx = (x * x).sum(-1, keepdim=True)
    yy = (y * y).sum(-1, keepdim=True).transpose(-1, -2)
    return (xx + yy - 2 * x @ y.transpose(-1, -2)).clamp_min(0) / 2


@register("loss", "rdpp_cosine")
class ReverseDistillationCosine(WeightedLoss):
    """Reads ``outputs['teacher']`` and ``outputs['student']``: lists of (B, C, H, W) maps."""

    def forward(self, outputs: dict, batch: dict, step: int) -> Tensor:
        total = 0.0
        for t, s in zip(outputs["teacher"], outputs["student"]):
            total = total + (1 - F.cosine_similarity(t.detach().float().flatten(1), s.float().flatten(1), dim=1)).mean()
        return total


@register("loss", "rdpp_projection")
class ProjectionLoss(WeightedLoss):
    """SSOT + reconstruction + contrast on the multi-projection layer (weights as the official code)."""

    def __init__(
        self,
        weight: float = 0.2,
        ssot: float = 1.0,
        reconstruction: float = 0.01,
        contrast: float = 0.1,
        normaliser: float = 1.11,
        margin: float = 0.5,
        blur: float = 0.05,
        scaling: float = 0.95,
        diameter: float = 1.0e7,
    ) -> None:
        super().__init__(weight)
        self.ssot_weight, self.reconstruction_weight, self.contrast_weight = ssot, reconstruction, contrast
        self.normaliser, self.margin = normaliser, margin
        self.sinkhorn = geomloss.SamplesLoss(
            loss="sinkhorn",
            p=2,
            blur=blur,
            scaling=scaling,
            diameter=diameter,
            debias=True,
            backend="tensorized",
            cost=half_squared_distances,
        )

    def terms(self, outputs: dict) -> dict[str, Tensor]:
        """The three unweighted terms, summed over levels."""
        ssot = reconstruction = contrast = 0.0
        normal, noisy, teacher_noisy = outputs["projected"], outputs["projected_noisy"], outputs["teacher_noisy"]
        with torch.autocast(normal[0].device.type, enabled=False):
            batch = normal[0].shape[0]
            order = torch.randperm(batch, device=normal[0].device)
            for p, q, t in zip(normal, noisy, teacher_noisy):
                p, q, t = p.float(), q.float(), t.detach().float()
                if self.ssot_weight:  # ssot=0 skips the Sinkhorn solve
                    flat = torch.softmax(p.flatten(1), dim=-1)
                    ssot = ssot + self.sinkhorn(flat, flat[order])
                reconstruction = reconstruction + (1 - F.cosine_similarity(q, p, dim=1)).mean()
                cos = F.cosine_similarity(t.flatten(1), p.flatten(1), dim=1)
                contrast = contrast + (cos - self.margin).clamp_min(0).mean()
        return {"ssot": ssot, "reconstruction": reconstruction, "contrast": contrast}

    def forward(self, outputs: dict, batch: dict, step: int) -> Tensor:
        terms = self.terms(outputs)
        total = (
            self.ssot_weight * terms["ssot"]
            + self.reconstruction_weight * terms["reconstruction"]
            + self.contrast_weight * terms["contrast"]
        )
        return total / self.normaliser
