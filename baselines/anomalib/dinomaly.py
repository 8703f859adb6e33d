"""anomalib's Dinomaly on our ViT-S/14 weights: the side-by-side rows of bench suite ``inference`` and a
trainable ``model=anomalib_dinomaly`` (:class:`AnomalibDinomaly`) for ``+experiment=dinomaly_vs_anomalib``.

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
import torch.nn.functional as F
from timm.data import IMAGENET_DEFAULT_MEAN, IMAGENET_DEFAULT_STD
from torch import Tensor, nn

from baselines.rdpp.model import resize_input
from pico_lab.backbones.imgfocus import imgfocus_state_dict
from pico_lab.backbones.weights import load_strict
from pico_lab.data.batch_pairs import with_partners
from pico_lab.models.base import AnomalyModel
from pico_lab.registry import register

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


@register("model", "anomalib_dinomaly")
class AnomalibDinomaly(AnomalyModel):
    """anomalib 2.7's ``DinomalyModel`` trained and tested by our LightningModule and evaluator.

    What is anomalib's: the bottleneck, decoder, their initialisation (``Dinomaly._initialize_trainable_modules``:
    truncated normal std 0.01 for Linear layers, seeded by ``seed``), which parameters train (bottleneck +
    decoder, encoder frozen, as ``Dinomaly.__init__``), the loss (``DinomalyModel.forward`` in training mode:
    its ``CosineHardMiningLoss`` with the hard-mining ramp of 1,000 absolute steps), the anomaly map and the
    score (eval mode: ``InferenceBatch.anomaly_map`` unsmoothed at the input size, ``pred_score`` the mean of the
    top 1 % of the smoothed map). Its optimiser and schedule are ``conf/protocol/official/anomalib_dinomaly.yaml``
    (StableAdamW and WarmCosineScheduler with anomalib's ``TRAINING_CONFIG``, clip 0.1).

    What is ours: the data (the same batches of 16 images, partners included), ImageNet normalisation of our
    [0, 1] images (anomalib's PreProcessor; its 448/392 resize-crop is replaced by ``input_size``), the map
    resized bilinearly to the mask size. ``uncertainty``: the map's mean (anomalib has none).
    """

    def __init__(self, input_size: int = 224, cache_dir: str | None = None, seed: int = 0) -> None:
        super().__init__()
        from anomalib.models.image.dinomaly.lightning_model import Dinomaly

        self.model = build_anomalib_dinomaly(cache_dir, seed)
        self.model.requires_grad_(False)
        for module in (self.model.bottleneck, self.model.decoder):
            module.requires_grad_(True)
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            Dinomaly._initialize_trainable_modules(nn.ModuleList([self.model.bottleneck, self.model.decoder]))
        self.input_size = int(input_size)
        self.register_buffer("mean", torch.tensor(IMAGENET_DEFAULT_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_DEFAULT_STD).view(1, 3, 1, 1), persistent=False)

    def _input(self, image: Tensor) -> Tensor:
        return (resize_input(image, self.input_size) - self.mean.to(image)) / self.std.to(image)

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [*self.model.bottleneck.parameters(), *self.model.decoder.parameters()]

    def compute_losses(self, batch: dict, step: int) -> dict[str, Tensor]:
        batch = with_partners(batch)
        self.model.train(self.training)
        if not self.training:  # validation: anomalib's loss exists only in training mode
            return {}
        return {"anomalib": self.model(self._input(batch["image"]), global_step=step)}

    def forward(self, batch: dict) -> dict[str, Tensor]:
        return self.predict(batch)

    def predict(self, batch: dict) -> dict[str, Tensor]:
        size = tuple(batch["mask"].shape[-2:]) if "mask" in batch else tuple(batch["image"].shape[-2:])
        self.model.eval()
        with torch.no_grad():
            out = self.model(self._input(batch["image"]))
        maps = F.interpolate(out.anomaly_map.float(), size=size, mode="bilinear", align_corners=False)
        return {
            "anomaly_map": maps,
            "pred_score": out.pred_score.float().flatten(),
            "uncertainty": maps.flatten(1).mean(dim=1),
        }


def anomalib_warm_cosine(optimizer: torch.optim.Optimizer, total_steps: int | None = None):
    """anomalib's ``WarmCosineScheduler`` with its ``TRAINING_CONFIG`` (2e-3 -> 2e-4, 100 warm-up iterations from
    0) over the run's ``total_steps``, stepped every optimiser step (our LightningModule's interval; anomalib's
    ``configure_optimizers`` returns it without an interval, so Lightning steps it once per *epoch*: README)."""
    from anomalib.models.image.dinomaly.components.optimizer import WarmCosineScheduler
    from anomalib.models.image.dinomaly.lightning_model import TRAINING_CONFIG

    if not total_steps or total_steps <= 100:
        raise ValueError(f"anomalib_warm_cosine needs total_steps > 100 (its warm-up), got {total_steps}")
    return WarmCosineScheduler(optimizer, **{**TRAINING_CONFIG["scheduler"], "total_iters": int(total_steps)})
