"""INP-Former's two transformer blocks (Luo et al., "Exploring Intrinsic Normal Prototypes within a Single
Image for Universal Anomaly Detection", CVPR 2025, §3.2-3.3; official luow23/INP-Former
``models/vision_transformer.py``).

- :class:`AggregationBlock` (INP extractor): the learnable INP tokens are the queries of a softmax
  cross-attention over the image's patch tokens (keys/values; the same pre-LayerNorm applied to both),
  with a residual, then an MLP with a residual.
- :class:`PrototypeBlock` (INP-guided decoder): the patch tokens are queries and the INPs keys/values;
  q and k are L2-normalised, scaled by a learnable per-head factor (init 1) and passed through ReLU
  instead of a softmax; the attention output *replaces* the tokens (no residual), then an MLP with a
  residual. Decoding only from prototypes stops the decoder from copying anomalous tokens.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pico_lab.models.attention import Mlp, merge_heads, split_heads


class AggregationAttention(nn.Module):
    """Softmax cross-attention: queries from ``x`` (B, T, C), keys and values from ``y`` (B, N, C)."""

    def __init__(self, dim: int, heads: int, qkv_bias: bool = True) -> None:
        super().__init__()
        self.heads, self.scale = heads, (dim // heads) ** -0.5
        self.q, self.kv, self.proj = (
            nn.Linear(dim, dim, bias=qkv_bias),
            nn.Linear(dim, 2 * dim, bias=qkv_bias),
            nn.Linear(dim, dim),
        )

    def forward(self, x: Tensor, y: Tensor) -> Tensor:
        q = split_heads(self.q(x), self.heads)
        k, v = (split_heads(t, self.heads) for t in self.kv(y).chunk(2, dim=-1))
        attn = ((q @ k.transpose(-2, -1)) * self.scale).softmax(dim=-1)
        return self.proj(merge_heads(attn @ v))


class PrototypeAttention(nn.Module):
    """ReLU attention of tokens (queries) over prototypes (keys/values) with L2-normalised q, k."""

    def __init__(self, dim: int, heads: int, qkv_bias: bool = True) -> None:
        super().__init__()
        self.heads = heads
        self.learn_scale = nn.Parameter(torch.ones(heads, 1, 1))
        self.q, self.kv, self.proj = (
            nn.Linear(dim, dim, bias=qkv_bias),
            nn.Linear(dim, 2 * dim, bias=qkv_bias),
            nn.Linear(dim, dim),
        )

    def forward(self, x: Tensor, prototypes: Tensor) -> Tensor:
        q = F.normalize(split_heads(self.q(x), self.heads), dim=-1)
        k, v = (split_heads(t, self.heads) for t in self.kv(prototypes).chunk(2, dim=-1))
        attn = F.relu((q @ F.normalize(k, dim=-1).transpose(-2, -1)) * self.learn_scale)
        return self.proj(merge_heads(attn @ v))


class AggregationBlock(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: float = 4.0, qkv_bias: bool = True, norm_eps: float = 1e-8):
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(dim, eps=norm_eps), nn.LayerNorm(dim, eps=norm_eps)
        self.attn = AggregationAttention(dim, heads, qkv_bias)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))

    def forward(self, prototypes: Tensor, tokens: Tensor) -> Tensor:
        prototypes = prototypes + self.attn(self.norm1(prototypes), self.norm1(tokens))
        return prototypes + self.mlp(self.norm2(prototypes))


class PrototypeBlock(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: float = 4.0, qkv_bias: bool = True, norm_eps: float = 1e-8):
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(dim, eps=norm_eps), nn.LayerNorm(dim, eps=norm_eps)
        self.attn = PrototypeAttention(dim, heads, qkv_bias)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))

    def forward(self, tokens: Tensor, prototypes: Tensor) -> Tensor:
        tokens = self.attn(self.norm1(tokens), self.norm1(prototypes))  # no residual (official)
        return tokens + self.mlp(self.norm2(tokens))
