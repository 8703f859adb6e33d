"""The frozen-encoder wrapper every ``backbone`` plugin is: normalise, run in bf16 or fp32, stay frozen.

A backbone takes images (B, 3, H, W) in [0, 1] RGB, normalises them with its own mean/std,
runs its feature extractor (:class:`~pico_lab.backbones.vit.ViTTokens` or
:class:`~pico_lab.backbones.cnn.CNNPyramid`) under bf16 autocast or in fp32, and returns a
list of float32 features, one per requested layer. Its parameters never require grad and it
stays in ``eval()`` even when a parent module calls ``.train()`` (dropout off, BatchNorm
statistics fixed) — the "frozen pretrained encoder" of Dinomaly / RD++ / MSFlow (their papers' setting).
Gradients still flow to the *input* when it requires grad (a trainable Stage I before it).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from pico_lab.backbones.vit import maps_to_tokens, tokens_to_maps

#: ``precision`` values: bf16 autocast inside ``forward`` (outputs float32), or plain fp32.
PRECISIONS: tuple[str, ...] = ("bf16", "fp32")


class FrozenBackbone(nn.Module):
    """Frozen feature extractor. Attributes: ``name``, ``kind`` ("vit" | "cnn"), ``layers``, ``out_channels``."""

    def __init__(
        self,
        encoder: nn.Module,
        name: str,
        mean: Sequence[float],
        std: Sequence[float],
        precision: str = "bf16",
    ) -> None:
        super().__init__()
        if precision not in PRECISIONS:
            raise ValueError(f"backbone {name}: precision={precision!r}; expected one of {list(PRECISIONS)}")
        if len(mean) != 3 or len(std) != 3 or min(std) <= 0:
            raise ValueError(f"backbone {name}: mean/std need 3 values each (std > 0); got mean={mean}, std={std}")
        self.name = name
        self.precision = precision
        self.encoder = encoder
        self.kind: str = encoder.kind
        self.layers: list[int] = list(encoder.layers)
        self.out_channels: list[int] = list(encoder.out_channels)
        # Not persistent: the state dict holds only the pretrained weights.
        self.register_buffer("mean", torch.tensor(list(mean), dtype=torch.float32).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(list(std), dtype=torch.float32).view(1, 3, 1, 1), persistent=False)
        self.requires_grad_(False)
        super().train(False)

    def train(self, mode: bool = True) -> FrozenBackbone:
        """Always eval: a parent's ``.train()`` (Lightning calls it every epoch) leaves the encoder frozen."""
        return super().train(False)

    # ViT helpers -------------------------------------------------------------------------------
    def _require_vit(self, what: str) -> nn.Module:
        if self.kind != "vit":
            raise AttributeError(f"backbone {self.name} is a {self.kind} backbone; {what} exists only for ViTs")
        return self.encoder

    @property
    def patch_size(self) -> int:
        return self._require_vit("patch_size").patch_size

    def grid(self, height: int, width: int) -> tuple[int, int]:
        """Token grid (gh, gw) for an image of ``height`` x ``width``; clear error when the patch does not divide it."""
        return self._require_vit("grid()").grid(height, width)

    def tokens_to_maps(self, tokens: Tensor | Sequence[Tensor], grid: tuple[int, int] | None = None):
        """Patch tokens (B, N, C) -> maps (B, C, gh, gw) (a tensor or a list); square grid when ``grid`` is None."""
        self._require_vit("tokens_to_maps()")
        if isinstance(tokens, Tensor):
            return tokens_to_maps(tokens, grid)
        return [tokens_to_maps(t, grid) for t in tokens]

    def maps_to_tokens(self, maps: Tensor | Sequence[Tensor]):
        """Maps (B, C, gh, gw) -> tokens (B, gh*gw, C) (a tensor or a list)."""
        if isinstance(maps, Tensor):
            return maps_to_tokens(maps)
        return [maps_to_tokens(m) for m in maps]

    # Forward -----------------------------------------------------------------------------------
    def forward(self, images: Tensor) -> list[Tensor]:
        """Features per requested layer, float32: tokens (B, N, C) for ViTs, maps (B, C, h, w) for CNNs."""
        if images.ndim != 4 or images.shape[1] != 3 or not images.is_floating_point():
            raise ValueError(
                f"backbone {self.name} expects float images (B, 3, H, W) in [0, 1]; "
                f"got {images.dtype} of shape {tuple(images.shape)}"
            )
        x = (images.float() - self.mean) / self.std
        # enabled=False for fp32 also switches off an outer autocast (e.g. Trainer precision="bf16-mixed").
        with torch.autocast(device_type=x.device.type, dtype=torch.bfloat16, enabled=self.precision == "bf16"):
            features = self.encoder(x)
        return [f.float() for f in features]

    def extra_repr(self) -> str:
        return f"name={self.name!r}, kind={self.kind!r}, layers={self.layers}, precision={self.precision!r}"
