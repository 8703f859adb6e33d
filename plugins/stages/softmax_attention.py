"""A softmax-attention decoder (standard ViT self-attention, O(N^2) in tokens): the reference that
shows what LA3's and Dinomaly's linear attention save as the token count grows (``task=bench``)."""

from __future__ import annotations

from functools import partial

import torch.nn.functional as F
from torch import Tensor, nn

from pico_lab.models.attention import StackedDecoder, init_weights, merge_heads, split_heads
from pico_lab.registry import register


class SoftmaxAttention(nn.Module):
    def __init__(self, dim: int, heads: int = 8, qkv_bias: bool = True) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, dim * 3, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        q, k, v = (split_heads(t, self.heads) for t in self.qkv(x).chunk(3, dim=-1))
        return self.proj(merge_heads(F.scaled_dot_product_attention(q, k, v)))


@register("stage", "softmax_attention")
class SoftmaxAttentionDecoder(StackedDecoder):
    def __init__(
        self,
        dim: int = 384,
        depth: int = 8,
        heads: int = 6,
        mlp_ratio: float = 4.0,
        qkv_bias: bool = True,
        norm_eps: float = 1e-8,
    ) -> None:
        super().__init__(
            dim,
            partial(SoftmaxAttention, heads=heads, qkv_bias=qkv_bias),
            depth=depth,
            mlp_ratio=mlp_ratio,
            norm_eps=norm_eps,
        )
        init_weights(self)
