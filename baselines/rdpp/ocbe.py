"""RD's one-class bottleneck embedding (OCBE: multi-scale feature fusion + one-class embedding).

Deng & Li, "Anomaly Detection via Reverse Distillation from One-Class Embedding", CVPR 2022, §3.2;
RD++ keeps it unchanged (official ``model/resnet.py`` ``BN_layer`` with ``AttnBottleneck`` x 3).
For a teacher pyramid with channels (c1, c2, c3) at strides (s, 2s, 4s):

- MFF: level 1 goes through conv3x3(c1 -> c2, stride 2) + BN + ReLU, conv3x3(c2 -> c3, stride 2) + BN
  + ReLU; level 2 through conv3x3(c2 -> c3, stride 2) + BN + ReLU; level 3 as is; concatenated (3 c3).
- OCE: ``depth`` ResNet bottleneck blocks (1x1 -> 3x3 -> 1x1, BN, residual), the first with stride 2
  and a 1x1 stride-2 projection shortcut, to ``embed_dim`` channels at stride 8s.

WideResNet50-2 (256, 512, 1024) gives the official sizes: width 1024, embed_dim 2048. Other
pyramids keep those ratios: ``width = c3``, ``embed_dim = 2 c3`` unless set.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn


def conv_bn_relu(c_in: int, c_out: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class BottleneckBlock(nn.Module):
    """ResNet bottleneck: 1x1 (width) -> 3x3 (width, stride) -> 1x1 (out), BN after each, residual, ReLU."""

    def __init__(self, c_in: int, width: int, c_out: int, stride: int = 1) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(c_in, width, 1, bias=False),
            nn.BatchNorm2d(width),
            nn.ReLU(inplace=True),
            nn.Conv2d(width, width, 3, stride, 1, bias=False),
            nn.BatchNorm2d(width),
            nn.ReLU(inplace=True),
            nn.Conv2d(width, c_out, 1, bias=False),
            nn.BatchNorm2d(c_out),
        )
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or c_in != c_out:
            self.shortcut = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: Tensor) -> Tensor:
        return self.relu(self.body(x) + self.shortcut(x))


class OneClassBottleneck(nn.Module):
    """MFF + OCE: three teacher(-projected) levels -> one compact embedding (B, embed_dim, h/2, w/2)."""

    def __init__(
        self, channels: Sequence[int], depth: int = 3, width: int | None = None, embed_dim: int | None = None
    ) -> None:
        super().__init__()
        if len(channels) != 3:
            raise ValueError(f"RD++ OCBE fuses exactly 3 teacher levels, got channels {list(channels)}")
        c1, c2, c3 = (int(c) for c in channels)
        self.width = int(width or c3)
        self.embed_dim = int(embed_dim or 2 * c3)
        self.level1 = nn.Sequential(conv_bn_relu(c1, c2, 2), conv_bn_relu(c2, c3, 2))
        self.level2 = conv_bn_relu(c2, c3, 2)
        blocks = [BottleneckBlock(3 * c3, self.width, self.embed_dim, stride=2)]
        blocks += [BottleneckBlock(self.embed_dim, self.width, self.embed_dim) for _ in range(depth - 1)]
        self.oce = nn.Sequential(*blocks)
        for m in self.modules():  # torchvision ResNet init, as the official code
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, features: Sequence[Tensor]) -> Tensor:
        f1, f2, f3 = features
        fused = torch.cat([self.level1(f1), self.level2(f2), f3], dim=1)
        return self.oce(fused)
