"""A softmax-attention decoder (standard ViT self-attention, O(N^2) in tokens): the reference that
shows what LA3's and Dinomaly's linear attention save as the token count grows (``task=bench``)."""

from __future__ import annotations

import torch.nn.functional as F

from pico_lab.models.attention import AttentionDecoder
from pico_lab.registry import register


@register("stage", "softmax_attention")
class SoftmaxAttentionDecoder(AttentionDecoder):
    """:class:`~pico_lab.models.attention.AttentionDecoder` with ``scaled_dot_product_attention``."""

    attend = staticmethod(F.scaled_dot_product_attention)

    def __init__(
        self,
        dim: int = 384,
        depth: int = 8,
        heads: int = 6,
        mlp_ratio: float = 4.0,
        qkv_bias: bool = True,
        norm_eps: float = 1e-8,
    ) -> None:
        super().__init__(dim, depth, heads, mlp_ratio, qkv_bias, norm_eps)
