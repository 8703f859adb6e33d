"""The reverse-distillation student: a ResNet run backwards (RD, CVPR 2022, §3.3; ``model/de_resnet.py``).

Three stages turn the OCBE embedding back into a pyramid like the teacher's, deepest level first:
each stage is ``depths[i]`` "de-bottleneck" blocks (1x1 -> 2x2 transposed conv with stride 2 in the
first block, 3x3 otherwise -> 1x1, BN after each, residual with a stride-2 transposed-conv shortcut,
ReLU). ``de_wide_resnet50_2`` has depths (3, 4, 6), outputs (1024, 512, 256) and bottleneck widths
half the output (512, 256, 128): ``width_ratio=0.5``. The outputs are returned shallow-first, in the
teacher's order.

``output_relu``: the official block ends in ReLU, which suits ResNet teachers (post-ReLU features).
Teachers with signed features (EfficientNet's linear bottleneck outputs) need ``False`` on the last
block of each stage, or the student could never reproduce their negative values.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch.nn.functional as F
from torch import Tensor, nn


class DeBottleneckBlock(nn.Module):
    def __init__(self, c_in: int, width: int, c_out: int, upsample: bool, relu: bool = True) -> None:
        super().__init__()
        spatial = (
            nn.ConvTranspose2d(width, width, 2, 2, bias=False)
            if upsample
            else nn.Conv2d(width, width, 3, 1, 1, bias=False)
        )
        self.body = nn.Sequential(
            nn.Conv2d(c_in, width, 1, bias=False),
            nn.BatchNorm2d(width),
            nn.ReLU(inplace=True),
            spatial,
            nn.BatchNorm2d(width),
            nn.ReLU(inplace=True),
            nn.Conv2d(width, c_out, 1, bias=False),
            nn.BatchNorm2d(c_out),
        )
        self.shortcut: nn.Module = nn.Identity()
        if upsample or c_in != c_out:
            shortcut = (
                nn.ConvTranspose2d(c_in, c_out, 2, 2, bias=False) if upsample else nn.Conv2d(c_in, c_out, 1, bias=False)
            )
            self.shortcut = nn.Sequential(shortcut, nn.BatchNorm2d(c_out))
        self.relu = nn.ReLU(inplace=True) if relu else nn.Identity()

    def forward(self, x: Tensor) -> Tensor:
        return self.relu(self.body(x) + self.shortcut(x))


class ReverseDecoder(nn.Module):
    """``forward(embedding) -> [level 1, level 2, level 3]`` with the teacher's channels and sizes."""

    def __init__(
        self,
        embed_dim: int,
        channels: Sequence[int],
        depths: Sequence[int] = (3, 4, 6),
        width_ratio: float = 0.5,
        output_relu: bool = True,
    ) -> None:
        super().__init__()
        if len(depths) != len(channels):
            raise ValueError(f"RD++ decoder: {len(depths)} stage depths for {len(channels)} teacher levels")
        stages = []
        c_in = int(embed_dim)
        for c_out, depth in zip(reversed([int(c) for c in channels]), depths):
            width = max(1, int(round(c_out * width_ratio)))
            blocks = [DeBottleneckBlock(c_in, width, c_out, upsample=True, relu=output_relu or depth > 1)]
            blocks += [
                DeBottleneckBlock(c_out, width, c_out, upsample=False, relu=output_relu or i < depth - 2)
                for i in range(depth - 1)
            ]
            stages.append(nn.Sequential(*blocks))
            c_in = c_out
        self.stages = nn.ModuleList(stages)
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: Tensor, sizes: Sequence[tuple[int, int]] | None = None) -> list[Tensor]:
        """``sizes``: the teacher's level sizes, shallow-first. Where the image side is not a multiple of
        twice the teacher's deepest stride (WideResNet at 256 px always is), a stage output is resized
        bilinearly to its teacher level before the next stage, so that every level can be compared."""
        targets = list(reversed(list(sizes))) if sizes is not None else [None] * len(self.stages)
        outputs = []
        for stage, size in zip(self.stages, targets):
            x = stage(x)
            if size is not None and tuple(x.shape[-2:]) != tuple(size):
                x = F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=False)
            outputs.append(x)
        return outputs[::-1]
