"""DIR — the disentangled invariance regulariser (paper §4.3, weight alpha; the paper gives no formula).

Defined here as an invariance penalty on the bottleneck output z (Stage II) between samples of the
same object under different conditions found in the batch:
- illumination pairs (same object and view): token-wise 1 - cos(z_a[t], z_b[t]), averaged over tokens;
- pose pairs (same object, different view): 1 - cos(mean_t z_a, mean_t z_b) on pooled features,
  since tokens are not aligned across views.
DIR = mean of the two terms that have pairs in the batch (0 when the batch has none).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from pico_lab.data.batch_pairs import illumination_pairs, pose_pairs
from pico_lab.models.base import WeightedLoss
from pico_lab.registry import register


@register("loss", "dir")
class DisentangledInvarianceRegulariser(WeightedLoss):
    """Reads ``outputs['latent']`` (B, N, C) and the batch's category/object/view/illumination."""

    def __init__(self, weight: float = 0.1, illumination_term: bool = True, pose_term: bool = True) -> None:
        super().__init__(weight)
        self.illumination_term, self.pose_term = illumination_term, pose_term

    def forward(self, outputs: dict, batch: dict, step: int) -> Tensor:
        z = outputs["latent"].float()
        terms = []
        if self.illumination_term:
            a, b = illumination_pairs(batch)
            if len(a):
                terms.append((1 - F.cosine_similarity(z[a], z[b], dim=-1)).mean())
        if self.pose_term:
            a, b = pose_pairs(batch)
            if len(a):
                pooled = z.mean(dim=1)
                terms.append((1 - F.cosine_similarity(pooled[a], pooled[b], dim=-1)).mean())
        return torch.stack(terms).mean() if terms else z.sum() * 0.0
