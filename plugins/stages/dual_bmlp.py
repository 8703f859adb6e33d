"""Stage II: the dual-path spectral-filtering bottleneck MLP (paper §3.3).

    g     = sigmoid(Conv1D(AvgPool(z_in)))                         (ECA-style channel gate)
    z_out = PreNorm( g ⊙ F_high(z_in) + (1 - g) ⊙ F_low(z_in) )

F_high expands C -> 4C -> C (fine detail), F_low compresses C -> C/r -> C (a low-rank bottleneck).
The paper does not say where PreNorm and DropPath sit; here LayerNorm normalises the input of
both paths (pre-norm) and DropPath drops the expansion path F_high per sample during training
(stochastic depth on the high-capacity branch; dropping both branches of a sample would zero z and
make the decoder's LayerNorm degenerate, so the compression path always stays). As in Dinomaly's
noisy bottleneck, dropout perturbs the input so
the decoder cannot learn an identity map; there is no residual connection around the bottleneck.
The ECA kernel size follows Wang et al. (2020): the odd integer nearest |log2(C)/gamma + b/gamma|.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from pico_lab.models.attention import init_weights
from pico_lab.registry import register


def eca_kernel_size(channels: int, gamma: float = 2.0, b: float = 1.0) -> int:
    k = int(abs(math.log2(channels) / gamma + b / gamma))
    return k if k % 2 else k + 1


def drop_path(x: Tensor, p: float, training: bool) -> Tensor:
    """Zero the whole path for a random subset of samples, rescaling the rest (stochastic depth)."""
    if p <= 0 or not training:
        return x
    keep = x.new_empty(x.shape[0], *([1] * (x.ndim - 1))).bernoulli_(1 - p)
    return x * keep / (1 - p)


@register("stage", "dual_bmlp")
class DualPathBottleneck(nn.Module):
    def __init__(
        self,
        dim: int = 384,
        expansion: int = 4,
        compression: int = 4,
        dropout: float = 0.2,
        drop_path: float = 0.1,
        eca_gamma: float = 2.0,
        eca_b: float = 1.0,
    ) -> None:
        super().__init__()
        self.dim, self.drop_path = dim, drop_path
        self.norm = nn.LayerNorm(dim)
        self.drop = nn.Dropout(dropout)
        self.high = nn.Sequential(
            nn.Linear(dim, dim * expansion), nn.GELU(), nn.Dropout(dropout), nn.Linear(dim * expansion, dim)
        )
        self.low = nn.Sequential(nn.Linear(dim, dim // compression), nn.GELU(), nn.Linear(dim // compression, dim))
        k = eca_kernel_size(dim, eca_gamma, eca_b)
        self.gate_conv = nn.Conv1d(1, 1, kernel_size=k, padding=k // 2, bias=False)
        init_weights(self)

    def gate(self, z: Tensor) -> Tensor:
        """g in [0, 1]^C per sample: sigmoid(Conv1D over channels of the token-average)."""
        pooled = z.mean(dim=1, keepdim=True)  # (B, 1, C): AvgPool over tokens
        return torch.sigmoid(self.gate_conv(pooled))

    def forward(self, z: Tensor) -> Tensor:
        h = self.drop(self.norm(z))
        g = self.gate(z)
        high = drop_path(self.high(h), self.drop_path, self.training)
        low = self.low(h)
        return g * high + (1 - g) * low
