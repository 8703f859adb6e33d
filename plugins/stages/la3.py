"""Stage III: the LA3 decoder — Light-Aware Linear Attention with Channel Attention Gating (paper §3.4).

    Attention(Q, K, V) = Clamp( phi(Q)(phi(K)^T V) / (phi(Q)(phi(K)^T 1) + eps) ) ⊙ W_CAG,   phi = ELU + 1

O(N d^2) in the number of tokens N. The paper leaves W_CAG and the clamp range open; here W_CAG is
a squeeze-and-excitation gate over channels computed from the token-mean of the attention output
(sigmoid of a C -> C/r -> C MLP), and the clamp bounds the attention output to [-clamp, clamp].
"""

from __future__ import annotations

from functools import partial

from torch import Tensor, nn

from pico_lab.models.attention import MultiHeadAttention, StackedDecoder, init_weights, linear_attention
from pico_lab.registry import register


class LA3Attention(MultiHeadAttention):
    """Linear attention, clamped, then gated per channel (W_CAG) before the projection.

    Under bf16 autocast the kernel runs in bf16 like the rest of the block: the matmuls and the sum
    over tokens accumulate in fp32 inside the CPU kernels and only their results are rounded (an
    explicit fp32 round trip made the decoder ~10 % slower; the outputs differ by ~1e-4 relative).
    """

    def __init__(
        self,
        dim: int,
        heads: int = 8,
        qkv_bias: bool = True,
        eps: float = 1e-6,
        clamp: float = 50.0,
        gate_reduction: int = 4,
    ) -> None:
        super().__init__(dim, heads, qkv_bias, attend=self._attend)
        self.eps, self.clamp = eps, clamp
        self.gate = nn.Sequential(
            nn.Linear(dim, dim // gate_reduction), nn.GELU(), nn.Linear(dim // gate_reduction, dim), nn.Sigmoid()
        )

    def _attend(self, q: Tensor, k: Tensor, v: Tensor) -> Tensor:
        return linear_attention(q, k, v, eps=self.eps).clamp(-self.clamp, self.clamp)

    def forward(self, x: Tensor) -> Tensor:
        out = self.mix(x)
        gate = self.gate(out.mean(dim=1, keepdim=True))  # W_CAG: (B, 1, C)
        return self.proj(out * gate)


@register("stage", "la3")
class LA3Decoder(StackedDecoder):
    """``depth`` pre-norm blocks whose token mixer is :class:`LA3Attention`."""

    def __init__(
        self,
        dim: int = 384,
        depth: int = 8,
        heads: int = 8,
        mlp_ratio: float = 4.0,
        qkv_bias: bool = True,
        eps: float = 1e-6,
        clamp: float = 50.0,
        gate_reduction: int = 4,
        norm_eps: float = 1e-8,
    ) -> None:
        attention = partial(
            LA3Attention, heads=heads, qkv_bias=qkv_bias, eps=eps, clamp=clamp, gate_reduction=gate_reduction
        )
        super().__init__(dim, attention, depth=depth, mlp_ratio=mlp_ratio, norm_eps=norm_eps)
        init_weights(self)
