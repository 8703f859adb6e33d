"""RD++'s multi-projection layer (Tien et al., CVPR 2023, §3.2; official ``utils/utils_train.py``).

One projection per teacher level: four 3x3 convolutions C -> C/2 -> C/4 -> C/2 -> C, each followed by
InstanceNorm and LeakyReLU. It maps teacher features of normal *and* synthetically corrupted images
into a compact space that the OCBE bottleneck and the student read; the SSOT, reconstruction and
contrast losses (:mod:`baselines.rdpp.losses`) shape it.
"""

from __future__ import annotations

from collections.abc import Sequence

from torch import Tensor, nn


class ProjectionLayer(nn.Sequential):
    """conv3x3 + InstanceNorm + LeakyReLU, four times: C -> C/2 -> C/4 -> C/2 -> C."""

    def __init__(self, channels: int) -> None:
        if channels < 4:
            raise ValueError(f"RD++ projection needs at least 4 channels per level, got {channels}")
        widths = [channels, channels // 2, channels // 4, channels // 2, channels]
        layers: list[nn.Module] = []
        for c_in, c_out in zip(widths[:-1], widths[1:]):
            layers += [nn.Conv2d(c_in, c_out, 3, padding=1), nn.InstanceNorm2d(c_out), nn.LeakyReLU()]
        super().__init__(*layers)


class MultiProjection(nn.Module):
    """A :class:`ProjectionLayer` per teacher level; ``forward(features) -> projected features``."""

    def __init__(self, channels: Sequence[int]) -> None:
        super().__init__()
        self.projections = nn.ModuleList(ProjectionLayer(int(c)) for c in channels)

    def forward(self, features: Sequence[Tensor]) -> list[Tensor]:
        if len(features) != len(self.projections):
            raise ValueError(f"RD++ projection has {len(self.projections)} levels, got {len(features)} feature maps")
        return [projection(f) for projection, f in zip(self.projections, features)]
