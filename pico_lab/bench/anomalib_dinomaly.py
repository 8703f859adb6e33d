"""anomalib's Dinomaly on our ViT-S/14 weights, for the side-by-side rows of bench suite ``inference``.

Needs the optional extra ``bench`` (``anomalib==2.7.0``; ``pip install -e '.[bench]'``). We build
``anomalib.models.image.dinomaly.torch_model.DinomalyModel`` (its own bottleneck, decoder, map and
score; the torch model, no Lightning module) with ``encoder_name="vit_small_patch14_dinov2"``: the
non-register DINOv2 ViT-S/14 ("small" in its ``DINO_ARCHITECTURES``: 384 channels, 6 heads, target
layers 2..9). All other constructor arguments keep anomalib's defaults.

In 2.7.0 the encoder is no longer anomalib's own DINOv2 ViT (``components/dinov2/vision_transformer.py``
and ``dinov2_loader.py`` were removed, see ``models/_legacy_compat.py``): ``DinomalyModel`` wraps
``timm.create_model(encoder_name, pretrained=True, dynamic_img_size=True)`` in
``models/components/feature_extractors/timm.py`` (``TimmFeatureExtractor``, ``output_fmt="NLC"``,
class token kept, no final norm). ``pretrained=True`` would download from a hub, so during the
construction only, the ``TimmFeatureExtractor`` name that ``dinomaly/torch_model.py`` calls is
replaced by one forcing ``pre_trained=False``. Our weights then load strictly into
``model.encoder.feature_extractor``.

Key mapping: the identity. :func:`pico_lab.backbones.imgfocus.imgfocus_state_dict` is already a
timm ``vit_small_patch14_dinov2`` state dict (``num_classes=0``): ``cls_token``, ``pos_embed``
(1, 1 + 37 x 37, 384; resized at run time to the input's grid, bicubic, no antialias, as anomalib
forces and as our encoder does), ``patch_embed.proj.*``, ``blocks.i.{norm1, attn.qkv (fused q, k, v),
attn.proj, ls1.gamma, norm2, mlp.fc1, mlp.fc2, ls2.gamma}``, ``norm.*``; no register tokens.
``tests/test_bench_anomalib.py`` checks anomalib's encoder tokens against ours to < 1e-4 (fp32).
"""

from __future__ import annotations

import logging
from importlib.metadata import version
from unittest import mock

import torch
from torch import nn

from pico_lab.backbones.imgfocus import imgfocus_state_dict
from pico_lab.backbones.weights import load_strict

log = logging.getLogger(__name__)

#: The anomalib release the adapter is written against (the ``bench`` extra pins it).
ANOMALIB_VERSION = "2.7.0"
#: timm name anomalib maps to its "small" architecture; the non-register variant, like our weights.
ENCODER_NAME = "vit_small_patch14_dinov2"
#: The ``pip`` hint shown when the extra is missing.
INSTALL_HINT = "pip install -e '.[bench]'"


def anomalib_available() -> bool:
    """Whether ``anomalib`` imports (the ``bench`` extra is installed)."""
    try:
        import anomalib  # noqa: F401
    except ModuleNotFoundError:
        return False
    return True


def build_anomalib_dinomaly(cache_dir: str | None = None, seed: int = 0) -> nn.Module:
    """anomalib's ``DinomalyModel`` (ViT-S/14, defaults otherwise) with our encoder weights, in eval mode.

    The bottleneck and decoder keep anomalib's random initialisation (seeded by ``seed``, without
    touching the global RNG): enough for timing, not a trained model.
    """
    from anomalib.models.components.feature_extractors import TimmFeatureExtractor
    from anomalib.models.image.dinomaly import torch_model

    installed = version("anomalib")
    if installed != ANOMALIB_VERSION:
        log.warning("anomalib %s installed; the adapter is written for %s", installed, ANOMALIB_VERSION)

    def no_download(*args, **kwargs) -> TimmFeatureExtractor:
        return TimmFeatureExtractor(*args, **{**kwargs, "pre_trained": False})

    with torch.random.fork_rng(), mock.patch.object(torch_model, "TimmFeatureExtractor", no_download):
        torch.manual_seed(seed)
        model = torch_model.DinomalyModel(encoder_name=ENCODER_NAME)
    load_strict(
        model.encoder.feature_extractor,
        imgfocus_state_dict(cache_dir),
        "dinov2_vits14_imgfocus (identity key mapping)",
    )
    return model.eval()
