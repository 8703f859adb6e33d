"""A multi-scale feature pyramid from any timm CNN, through timm's ``forward_intermediates`` API.

``layers`` index the model's ``feature_info`` (for ResNets: 0 = stem, 1..4 = layer1..layer4, so
RD++ / MSFlow's "layers 1-3" of WideResNet50-2 are ``[1, 2, 3]``; for EfficientNet-Lite0 the
five levels have strides 2, 4, 8, 16, 32). Everything after the deepest requested level
(later stages, head) is pruned with ``prune_intermediate_layers`` after the strict weight load.
``channels_last=True`` runs the convolutions in NHWC memory layout, which oneDNN prefers on CPU
(EfficientNet-Lite0 here: about 1.4x faster in fp32 and bf16); outputs are returned contiguous (NCHW).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from pico_lab.backbones.vit import check_layers


class CNNPyramid(nn.Module):
    """Feature maps (B, C_i, H_i, W_i) of the requested ``feature_info`` levels, from normalised images."""

    kind = "cnn"

    def __init__(self, model: nn.Module, layers: Sequence[int], channels_last: bool = True) -> None:
        super().__init__()
        info = getattr(model, "feature_info", None)
        if info is None or not hasattr(model, "forward_intermediates"):
            raise TypeError(
                f"{type(model).__name__} has no timm feature_info / forward_intermediates; "
                "pick a timm architecture that supports them (ResNet, EfficientNet, ConvNeXt, ...)"
            )
        self.layers = check_layers(layers, len(info), f"{type(self).__name__}({type(model).__name__})")
        self.out_channels = [int(info[i]["num_chs"]) for i in self.layers]
        self.reductions = [int(info[i]["reduction"]) for i in self.layers]
        model.prune_intermediate_layers(self.layers, prune_head=True)
        self.channels_last = bool(channels_last)
        self.model = model.to(memory_format=torch.channels_last) if self.channels_last else model

    def forward(self, x: Tensor) -> list[Tensor]:
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        maps = self.model.forward_intermediates(x, indices=self.layers, intermediates_only=True)
        return [m.contiguous() for m in maps]
