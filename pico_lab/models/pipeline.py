"""The canonicalization pipeline shared by PiCo and Dinomaly (paper §3, Fig. 3; DESIGN §5).

    image -> Stage I photometric -> frozen encoder (layers fused by mean) -> Stage II bottleneck
          -> Stage III decoder (8 blocks) -> scorer

Scorer (Dinomaly's ``cal_anomaly_maps``): per fused layer group g, the map 1 - cos(e_g, d_g) per token;
maps are averaged over groups, upsampled bilinearly to the mask size, smoothed with a Gaussian
(sigma 4, kernel 2*int(4 sigma + 0.5) + 1) and scored by the mean of their top 1 % pixels.
Uncertainty U (paper §3.6: squared L2 reconstruction error) is the mean over tokens and groups of
||e_g - d_g||^2 / C: a global familiarity signal, kept apart from the local anomaly score.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchvision.transforms.functional import gaussian_blur

from pico_lab.models.base import AnomalyModel, WeightedLoss, top_k_mean
from pico_lab.registry import register

log = logging.getLogger(__name__)


def gaussian_smooth(maps: Tensor, sigma: float) -> Tensor:
    if sigma <= 0:
        return maps
    kernel = 2 * int(4 * sigma + 0.5) + 1
    return gaussian_blur(maps, kernel_size=[kernel, kernel], sigma=[sigma, sigma])


def fuse(features: Sequence[Tensor], groups: Sequence[Sequence[int]]) -> list[Tensor]:
    """Mean of the listed layers for each group (Dinomaly's ``fuse_feature``)."""
    return [torch.stack([features[i] for i in group]).mean(dim=0) for group in groups]


@register("model", "pipeline")
class CanonicalizationPipeline(AnomalyModel):
    """Photometric stage, frozen encoder, bottleneck, decoder and scorer, each a plugin.

    ``encoder_groups`` / ``decoder_groups`` index the encoder's returned layers and the decoder's
    (deepest-first) outputs. ``feature_cache``: reuse encoder features of training images across
    epochs when nothing before the encoder trains (see :mod:`pico_lab.backbones.cache`).
    """

    def __init__(
        self,
        backbone: nn.Module,
        bottleneck: nn.Module,
        decoder: nn.Module,
        photometric: nn.Module | None = None,
        losses: Mapping[str, WeightedLoss] | None = None,
        encoder_groups: Sequence[Sequence[int]] = ((0, 1, 2, 3), (4, 5, 6, 7)),
        decoder_groups: Sequence[Sequence[int]] = ((0, 1, 2, 3), (4, 5, 6, 7)),
        score_fraction: float = 0.01,
        blur_sigma: float = 4.0,
        feature_cache: bool = True,
        cache_storage: str = "memory",
    ) -> None:
        super().__init__(losses)
        self.photometric = photometric if photometric is not None else nn.Identity()
        self.backbone = backbone
        self.bottleneck = bottleneck
        self.decoder = decoder
        self.encoder_groups = [list(g) for g in encoder_groups]
        self.decoder_groups = [list(g) for g in decoder_groups]
        self.score_fraction = score_fraction
        self.blur_sigma = blur_sigma
        self.use_feature_cache = feature_cache
        self.cache_storage = cache_storage
        self._cache = None
        self._check_shapes()

    # -- construction-time checks ------------------------------------------------------------------
    def _check_shapes(self) -> None:
        widths = list(self.backbone.out_channels)
        n_layers = len(widths)
        for name, groups, n in (("encoder_groups", self.encoder_groups, n_layers),
                                ("decoder_groups", self.decoder_groups, len(getattr(self.decoder, "blocks", [])))):
            bad = [i for g in groups for i in g if not 0 <= i < n]
            if bad:
                raise ValueError(f"{name} {groups} index {bad} outside the {n} available layers")
        if len(set(widths)) != 1:
            raise ValueError(f"the pipeline fuses encoder layers by mean, so they need one width; got {widths}")
        width = widths[0]
        probe = torch.zeros(1, 4, width)
        with torch.no_grad():
            was_training = self.bottleneck.training
            self.bottleneck.eval()
            try:
                z = self.bottleneck(probe)
            except RuntimeError as err:
                raise ValueError(f"bottleneck does not accept encoder tokens of shape {tuple(probe.shape)}: {err}") from err
            self.bottleneck.train(was_training)
            decoder_width = getattr(self.decoder, "dim", None)
            if z.shape != probe.shape or decoder_width != width:
                raise ValueError(
                    f"stage shapes do not fit: encoder tokens {tuple(probe.shape)} -> bottleneck output "
                    f"{tuple(z.shape)} -> decoder width {decoder_width} (all must be {width})"
                )

    # -- stages ------------------------------------------------------------------------------------
    @property
    def photometric_trainable(self) -> bool:
        return any(p.requires_grad for p in self.photometric.parameters())

    def prepare(self, train_batches) -> None:
        """Before fitting: pre-train Stage I once if it asks for it (then it is frozen)."""
        stage = self.photometric
        if hasattr(stage, "pretrain") and stage.pretrain_steps > 0 and not bool(stage.pretrained):
            stage.pretrain(train_batches)

    def encode(self, x_norm: Tensor, keys: Sequence[str] | None) -> list[Tensor]:
        cacheable = self.use_feature_cache and self.training and keys is not None and not self.photometric_trainable
        if not cacheable:
            return self.backbone(x_norm)
        if self._cache is None:
            from pico_lab.backbones.cache import FeatureCache

            self._cache = FeatureCache(self.backbone, storage=self.cache_storage)
        return self._cache(x_norm, list(keys))

    def forward(self, batch: dict) -> dict[str, Tensor]:
        image = batch["image"]
        outputs: dict = {"image": image}
        if hasattr(self.photometric, "decompose"):
            outputs["illumination"], x_norm = self.photometric.decompose(image)
        else:
            x_norm = self.photometric(image)
        outputs["x_norm"] = x_norm
        keys = batch.get("path")
        features = self.encode(x_norm, keys)
        fused = torch.stack(features).mean(dim=0)
        latent = self.bottleneck(fused)
        decoded = self.decoder(latent)
        outputs["latent"] = latent
        outputs["encoder_groups"] = fuse(features, self.encoder_groups)
        outputs["decoder_groups"] = fuse(decoded, self.decoder_groups)
        outputs["grid"] = self.backbone.grid(*image.shape[-2:])
        return outputs

    # -- scoring -----------------------------------------------------------------------------------
    def predict(self, batch: dict) -> dict[str, Tensor]:
        outputs = self(batch)
        gh, gw = outputs["grid"]
        distances, errors = [], []
        for enc, dec in zip(outputs["encoder_groups"], outputs["decoder_groups"]):
            enc, dec = enc.float(), dec.float()
            distances.append(1 - F.cosine_similarity(enc, dec, dim=-1))
            errors.append((enc - dec).pow(2).mean(dim=(1, 2)))
        token_map = torch.stack(distances).mean(dim=0).reshape(-1, 1, gh, gw)
        size = batch["mask"].shape[-2:] if "mask" in batch else batch["image"].shape[-2:]
        anomaly_map = gaussian_smooth(F.interpolate(token_map, size=size, mode="bilinear", align_corners=False),
                                      self.blur_sigma)
        return {
            "anomaly_map": anomaly_map,
            "pred_score": top_k_mean(anomaly_map, self.score_fraction),
            "uncertainty": torch.stack(errors).mean(dim=0),
        }
