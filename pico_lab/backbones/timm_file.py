"""``timm_file``: any timm architecture with weights from a local file (official DINOv2, WideResNet50-2, ...).

The file is read with ``torch.load(weights_only=True)``; ``state_dict_key`` picks a nested dict
(e.g. ``"model"``), ``strip_prefix`` removes a prefix such as ``"module."``. With
``timm_filter=True`` the architecture module's own ``checkpoint_filter_fn`` is applied first —
the function timm uses for its pretrained weights, which turns e.g. the official DINOv2
checkpoints (``mask_token``, ``register_tokens``) into timm names. The model is created at
its default size (518 px for DINOv2, so no position-embedding resampling happens at load time)
and the load is strict. Optional sha256. ViTs (timm ``VisionTransformer``) give patch tokens of
``layers`` (block indices); every other architecture gives feature maps of ``layers``
(``feature_info`` levels).
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from typing import Any

import timm
from timm.models.vision_transformer import VisionTransformer
from torch import nn

from pico_lab.backbones.base import FrozenBackbone
from pico_lab.backbones.cnn import CNNPyramid
from pico_lab.backbones.vit import ViTTokens
from pico_lab.backbones.weights import WeightsError, create_and_load, load_checkpoint, require_file, verify_sha256
from pico_lab.registry import register


def build_timm_from_file(
    arch: str,
    path: str,
    sha256: str | None = None,
    state_dict_key: str | None = None,
    strip_prefix: str = "",
    timm_filter: bool = True,
    model_kwargs: Mapping[str, Any] | None = None,
) -> nn.Module:
    """``timm.create_model(arch)`` with the weights in ``path`` strictly loaded (eval mode)."""
    what = f"timm_file({arch})"
    file = require_file(path, what)
    verify_sha256(file, sha256, what)
    if not timm.is_model(arch):
        raise ValueError(f"{what}: timm has no architecture {arch!r} (see timm.list_models())")
    state = load_checkpoint(file, what)
    if state_dict_key:
        if state_dict_key not in state or not isinstance(state[state_dict_key], Mapping):
            keys = list(state)[:8]
            raise WeightsError(f"{what}: {str(file)!r} has no dict under key {state_dict_key!r}; keys: {keys}")
        state = dict(state[state_dict_key])
    if strip_prefix:
        state = {k[len(strip_prefix) :] if k.startswith(strip_prefix) else k: v for k, v in state.items()}

    def filtered(model: nn.Module) -> dict:
        filter_fn = getattr(sys.modules[type(model).__module__], "checkpoint_filter_fn", None)
        return filter_fn(state, model) if timm_filter and filter_fn is not None else state

    return create_and_load(
        lambda: timm.create_model(arch, pretrained=False, **dict(model_kwargs or {})), filtered, str(file)
    )


@register("backbone", "timm_file")
class TimmFile(FrozenBackbone):
    """A timm model from a local weights file; ``kind`` is "vit" for ViTs, "cnn" (feature maps) otherwise.

    ``mean``/``std`` default to the architecture's timm ``pretrained_cfg``; ``pos_interpolation_*`` apply to
    ViTs, ``channels_last`` to CNNs.
    """

    def __init__(
        self,
        arch: str,
        path: str,
        layers: Sequence[int],
        sha256: str | None = None,
        precision: str = "bf16",
        state_dict_key: str | None = None,
        strip_prefix: str = "",
        timm_filter: bool = True,
        model_kwargs: Mapping[str, Any] | None = None,
        mean: Sequence[float] | None = None,
        std: Sequence[float] | None = None,
        pos_interpolation_offset: float = 0.0,
        pos_interpolation_antialias: bool = False,
        channels_last: bool = True,
        name: str | None = None,
    ) -> None:
        model = build_timm_from_file(arch, path, sha256, state_dict_key, strip_prefix, timm_filter, model_kwargs)
        if isinstance(model, VisionTransformer):
            encoder: nn.Module = ViTTokens(model, layers, pos_interpolation_offset, pos_interpolation_antialias)
        else:
            encoder = CNNPyramid(model, layers, channels_last)
        cfg = model.pretrained_cfg
        super().__init__(
            encoder,
            name or f"timm_file:{arch}",
            mean if mean is not None else cfg.get("mean", (0.485, 0.456, 0.406)),
            std if std is not None else cfg.get("std", (0.229, 0.224, 0.225)),
            precision,
        )
