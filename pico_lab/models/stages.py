"""Stages that need no plugin package: the identity (no Stage I, as in Dinomaly)."""

from __future__ import annotations

from torch import Tensor, nn

from pico_lab.registry import register


@register("stage", "identity")
class IdentityStage(nn.Module):
    """Returns its input unchanged; ``trainable`` is False so the feature cache applies."""

    trainable = False

    def forward(self, x: Tensor) -> Tensor:
        return x
