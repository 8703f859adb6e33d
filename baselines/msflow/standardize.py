"""A fixed per-channel standardisation of MSFlow's input features, fitted once on training images.

EfficientNet-Lite0's pooled features have per-channel std 7-9 (max ~60) where the official WideResNet
features are O(1); unnormalised, the flows must first learn an ~8x shrink. ``(f - mean_c) / std_c`` is an
invertible affine map (:meth:`ChannelStandardizer.inverse`), so the density model is unchanged up to the
constant log-determinant -sum_c log std_c per pixel, which no map or score depends on.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import torch
from torch import Tensor, nn


class ChannelStandardizer(nn.Module):
    """Per-level ``(C,)`` mean / std buffers (saved with the checkpoint); identity until :meth:`fit`."""

    def __init__(self, channels: Sequence[int], eps: float = 1e-6) -> None:
        super().__init__()
        self.eps = float(eps)
        for level, c in enumerate(channels):
            self.register_buffer(f"mean{level}", torch.zeros(c))
            self.register_buffer(f"std{level}", torch.ones(c))
        self.register_buffer("fitted", torch.tensor(False))
        self.levels = len(channels)

    def _stats(self, level: int) -> tuple[Tensor, Tensor]:
        return getattr(self, f"mean{level}").view(1, -1, 1, 1), getattr(self, f"std{level}").view(1, -1, 1, 1)

    @torch.no_grad()
    def fit(self, feature_batches: Iterable[Sequence[Tensor]]) -> None:
        """Mean and std over every pixel of every (B, C, H, W) feature map of the given batches (float64 sums)."""
        sums = [torch.zeros((), dtype=torch.float64)] * self.levels
        squares = list(sums)
        counts = [0] * self.levels
        for features in feature_batches:
            if len(features) != self.levels:
                raise ValueError(f"ChannelStandardizer: expected {self.levels} feature levels, got {len(features)}")
            for level, f in enumerate(features):
                flat = f.detach().double().transpose(0, 1).flatten(1)  # (C, B*H*W)
                sums[level] = sums[level] + flat.sum(1)
                squares[level] = squares[level] + flat.pow(2).sum(1)
                counts[level] += flat.shape[1]
        if not counts[0]:
            raise ValueError("ChannelStandardizer.fit got no feature batches (an empty training loader?)")
        for level in range(self.levels):
            mean = sums[level] / counts[level]
            var = (squares[level] / counts[level] - mean.pow(2)).clamp_min(0)
            getattr(self, f"mean{level}").copy_(mean.float())
            getattr(self, f"std{level}").copy_(var.sqrt().float().clamp_min(self.eps))
        self.fitted.fill_(True)

    def forward(self, features: Sequence[Tensor]) -> list[Tensor]:
        out = []
        for level, f in enumerate(features):
            mean, std = self._stats(level)
            out.append((f - mean.to(f)) / std.to(f))
        return out

    def inverse(self, features: Sequence[Tensor]) -> list[Tensor]:
        out = []
        for level, f in enumerate(features):
            mean, std = self._stats(level)
            out.append(f * std.to(f) + mean.to(f))
        return out
