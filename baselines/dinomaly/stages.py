"""Dinomaly's bottleneck and decoder (facts from guojiajeremy/Dinomaly, ``models/vision_transformer.py``).

- ``noisy_bmlp``: bMlp(C, 4C, C) with Dropout(0.2) at the input, after GELU and after fc2 — the
  "noisy bottleneck" that stops the decoder from learning an identity mapping.
- ``linear_attention``: 8 ViT blocks whose attention is LinearAttention2 (phi = ELU + 1, no clamp,
  no gate, no epsilon), qkv bias, LayerNorm eps 1e-8, MLP ratio 4.
"""

from __future__ import annotations

from torch import Tensor, nn

from pico_lab.models.attention import AttentionDecoder, init_weights, linear_attention
from pico_lab.registry import register


@register("stage", "noisy_bmlp")
class NoisyBottleneckMLP(nn.Module):
    def __init__(self, dim: int = 384, expansion: int = 4, dropout: float = 0.2) -> None:
        super().__init__()
        self.dim = dim
        self.drop = nn.Dropout(dropout)
        self.fc1, self.act, self.fc2 = nn.Linear(dim, dim * expansion), nn.GELU(), nn.Linear(dim * expansion, dim)
        init_weights(self)

    def forward(self, x: Tensor) -> Tensor:
        return self.drop(self.fc2(self.drop(self.act(self.fc1(self.drop(x))))))


@register("stage", "linear_attention")
class LinearAttentionDecoder(AttentionDecoder):
    """Dinomaly's decoder: :class:`~pico_lab.models.attention.AttentionDecoder` with ELU + 1 linear attention."""

    attend = staticmethod(linear_attention)
