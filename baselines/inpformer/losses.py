"""INP-Former's losses (Luo et al., CVPR 2025, §3.4; official ``utils.py`` and ``INP_Former_*.py``).

- ``inp_soft_mining``: ``global_cosine_hm_adaptive``. Per fused layer group, mean_b [1 - cos(flatten(e_b),
  flatten(d_b))] (cosine over the whole flattened map); the gradient reaching each decoder token is
  multiplied by (d / mean d)^y with d = 1 - cos(e, d) of that token over channels and the mean over
  the batch (y = 3): hard (badly reconstructed) tokens weigh more, easy ones less.
- ``inp_coherence``: mean over patch tokens of min_k (1 - cos(token, INP_k)) between the fused encoder
  tokens and the image's aggregated INPs (weight 0.2): every normal token should be close to one INP.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from pico_lab.models.base import WeightedLoss
from pico_lab.registry import register


def coherence_distance(tokens: Tensor, prototypes: Tensor) -> Tensor:
    """(B, N): min over prototypes (B, K, C) of 1 - cos with each token (B, N, C)."""
    distances = 1 - F.cosine_similarity(tokens.unsqueeze(2), prototypes.unsqueeze(1), dim=-1)
    return distances.min(dim=2).values


@register("loss", "inp_soft_mining")
class SoftMiningCosine(WeightedLoss):
    """Reads ``outputs['encoder_groups']`` / ``outputs['decoder_groups']``: lists of (B, N, C) tokens."""

    def __init__(self, weight: float = 1.0, exponent: float = 3.0) -> None:
        super().__init__(weight)
        self.exponent = exponent

    def forward(self, outputs: dict, batch: dict, step: int) -> Tensor:
        total = 0.0
        for enc, dec in zip(outputs["encoder_groups"], outputs["decoder_groups"]):
            enc, dec = enc.detach().float(), dec.float()
            total = total + (1 - F.cosine_similarity(enc.flatten(1), dec.flatten(1), dim=1)).mean()
            if dec.requires_grad:
                with torch.no_grad():
                    point = 1 - F.cosine_similarity(enc, dec, dim=-1)  # (B, N)
                    factor = (point / point.mean()).pow(self.exponent).unsqueeze(-1)
                dec.register_hook(lambda g, factor=factor: g * factor)
        return total / len(outputs["encoder_groups"])


@register("loss", "inp_coherence")
class INPCoherence(WeightedLoss):
    """Reads ``outputs['tokens']`` (B, N, C) fused encoder tokens and ``outputs['prototypes']`` (B, K, C)."""

    def __init__(self, weight: float = 0.2) -> None:
        super().__init__(weight)

    def forward(self, outputs: dict, batch: dict, step: int) -> Tensor:
        return coherence_distance(outputs["tokens"].float(), outputs["prototypes"].float()).mean()
