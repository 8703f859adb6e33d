"""Dinomaly's bottleneck and decoder (facts from guojiajeremy/Dinomaly, ``models/vision_transformer.py``).

- ``noisy_bmlp``: bMlp(C, 4C, C) with Dropout(0.2) at the input, after GELU and after fc2 — the
  "noisy bottleneck" that stops the decoder from learning an identity mapping.
- ``linear_attention``: 8 ViT blocks whose attention is LinearAttention2 (phi = ELU + 1, no clamp,
  no gate, no epsilon), qkv bias, LayerNorm eps 1e-8, MLP ratio 4.
"""

from __future__ import annotations

from functools import partial

from torch import Tensor, nn

from pico_lab.models.attention import StackedDecoder, init_weights, linear_attention, merge_heads, split_heads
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


class LinearAttention(nn.Module):
    def __init__(self, dim: int, heads: int = 8, qkv_bias: bool = True) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, dim * 3, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        q, k, v = (split_heads(t, self.heads) for t in self.qkv(x).chunk(3, dim=-1))
        return self.proj(merge_heads(linear_attention(q, k, v)))


@register("stage", "linear_attention")
class LinearAttentionDecoder(StackedDecoder):
    def __init__(
        self,
        dim: int = 384,
        depth: int = 8,
        heads: int = 8,
        mlp_ratio: float = 4.0,
        qkv_bias: bool = True,
        norm_eps: float = 1e-8,
    ) -> None:
        super().__init__(
            dim,
            partial(LinearAttention, heads=heads, qkv_bias=qkv_bias),
            depth=depth,
            mlp_ratio=mlp_ratio,
            norm_eps=norm_eps,
        )
        init_weights(self)
