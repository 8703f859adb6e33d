"""INP-Former (Luo et al., CVPR 2025) as a ``model`` plugin.

    image -> frozen ViT (blocks 2..9, class/register tokens removed) -> mean of all layers = tokens x
    INPs: ``num_prototypes`` learnable tokens -> aggregation block(s) over x -> image-specific INPs P
    x -> bottleneck MLP (C -> 4C -> C, no dropout) -> 8 prototype blocks reading P -> decoder layers
    encoder / decoder layers fused in groups [[0..3], [4..7]]; losses: soft-mining cosine + 0.2 coherence

Scoring (official ``utils.py`` ``evaluation_batch`` / ``cal_anomaly_maps``): per group 1 - cos over
channels per token, upsampled bilinearly (``align_corners=True``) to the image size, averaged over
groups, resized bilinearly to the mask size, smoothed with M2AD's Gaussian (sigma 4, radius 4 sigma, the
pipeline's ``gaussian_smooth``; the official repo's conv is a 5 x 5 kernel of sigma 4, README "Deviations"),
score = mean of the top 1 % pixels.
Uncertainty: mean over groups and tokens of ||e - d||^2 / C (the global reconstruction error).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from baselines.inpformer.blocks import AggregationBlock, PrototypeBlock
from pico_lab.backbones.cache import FeatureCache
from pico_lab.models.attention import Mlp
from pico_lab.models.base import AnomalyModel, WeightedLoss, top_k_mean
from pico_lab.models.pipeline import FusedEncoder, fuse, gaussian_smooth
from pico_lab.registry import register


def init_trainable(module: nn.Module, std: float = 0.01, bound: float = 0.03) -> None:
    """The official init: Linear weights truncated normal (std 0.01, cut at +-0.03), zero biases, unit LayerNorms."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.trunc_normal_(m.weight, std=std, a=-bound, b=bound)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.LayerNorm):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


@register("model", "inpformer")
class INPFormer(AnomalyModel):
    """INP extractor, bottleneck and INP-guided decoder on a frozen ViT; every size is a constructor argument."""

    def __init__(
        self,
        backbone: nn.Module,
        losses: Mapping[str, WeightedLoss] | None = None,
        num_prototypes: int = 6,
        aggregation_depth: int = 1,
        decoder_depth: int = 8,
        heads: int = 6,
        mlp_ratio: float = 4.0,
        qkv_bias: bool = True,
        norm_eps: float = 1e-8,
        bottleneck_dropout: float = 0.0,
        encoder_groups: Sequence[Sequence[int]] = ((0, 1, 2, 3), (4, 5, 6, 7)),
        decoder_groups: Sequence[Sequence[int]] = ((0, 1, 2, 3), (4, 5, 6, 7)),
        score_fraction: float = 0.01,
        blur_sigma: float = 4.0,
        feature_cache: bool = True,
        cache_storage: str = "file",
        init_std: float = 0.01,
        init_bound: float = 0.03,
    ) -> None:
        super().__init__(losses)
        if getattr(backbone, "kind", None) != "vit":
            raise ValueError(f"INP-Former needs a ViT backbone (tokens); got kind={getattr(backbone, 'kind', None)!r}")
        widths = set(backbone.out_channels)
        if len(widths) != 1:
            raise ValueError(
                f"INP-Former fuses encoder layers by mean, so they need one width; got {backbone.out_channels}"
            )
        dim = widths.pop()
        if dim % heads:
            raise ValueError(f"INP-Former: heads={heads} must divide the token width {dim}")
        bad = [i for g in (*encoder_groups, *decoder_groups) for i in g if not 0 <= i < len(backbone.out_channels)]
        if bad or any(i >= decoder_depth for g in decoder_groups for i in g):
            raise ValueError(
                f"INP-Former layer groups index {bad or list(decoder_groups)} outside the available layers"
            )
        self.encoder = FusedEncoder(backbone, encoder_groups)
        self.prototype_tokens = nn.Parameter(torch.randn(num_prototypes, dim))
        self.aggregation = nn.ModuleList(
            AggregationBlock(dim, heads, mlp_ratio, qkv_bias, norm_eps) for _ in range(aggregation_depth)
        )
        self.bottleneck = Mlp(dim, int(dim * mlp_ratio), drop=bottleneck_dropout)
        self.decoder = nn.ModuleList(
            PrototypeBlock(dim, heads, mlp_ratio, qkv_bias, norm_eps) for _ in range(decoder_depth)
        )
        for module in (self.aggregation, self.bottleneck, self.decoder):
            init_trainable(module, init_std, init_bound)
        self.decoder_groups = [list(g) for g in decoder_groups]
        self.score_fraction, self.blur_sigma = float(score_fraction), float(blur_sigma)
        self.use_feature_cache, self.cache_storage = feature_cache, cache_storage
        self._cache: FeatureCache | None = None

    @property
    def backbone(self) -> nn.Module:
        return self.encoder.backbone

    def encode(self, image: Tensor, keys: Sequence[str] | None) -> tuple[Tensor, list[Tensor]]:
        """(mean of all layers, encoder group means); training images are cached per path (frozen encoder)."""
        if not (self.use_feature_cache and self.training and keys is not None):
            with torch.no_grad():
                return self.encoder.split(self.encoder(image))
        if self._cache is None:
            self._cache = FeatureCache(self.encoder, storage=self.cache_storage, key="inpformer")
        with torch.autocast(image.device.type, enabled=False):  # cached features come back in float32
            return self.encoder.split(self._cache(image, list(keys)))

    def forward(self, batch: dict) -> dict[str, Tensor]:
        image = batch["image"]
        tokens, encoder_groups = self.encode(image, batch.get("path"))
        prototypes = self.prototype_tokens.unsqueeze(0).expand(tokens.shape[0], -1, -1)
        for block in self.aggregation:
            prototypes = block(prototypes, tokens)
        x = self.bottleneck(tokens)
        decoded = []
        for block in self.decoder:
            x = block(x, prototypes)
            decoded.append(x)
        return {
            "tokens": tokens,
            "prototypes": prototypes,
            "encoder_groups": encoder_groups,
            "decoder_groups": fuse(decoded[::-1], self.decoder_groups),
            "grid": self.backbone.grid(*image.shape[-2:]),
        }

    def predict(self, batch: dict) -> dict[str, Tensor]:
        outputs = self(batch)
        gh, gw = outputs["grid"]
        image_size = tuple(batch["image"].shape[-2:])
        size = tuple(batch["mask"].shape[-2:]) if "mask" in batch else image_size
        maps, errors = [], []
        for enc, dec in zip(outputs["encoder_groups"], outputs["decoder_groups"]):
            enc, dec = enc.float(), dec.float()
            token_map = (1 - F.cosine_similarity(enc, dec, dim=-1)).reshape(-1, 1, gh, gw)
            maps.append(F.interpolate(token_map, size=image_size, mode="bilinear", align_corners=True))
            errors.append((enc - dec).pow(2).mean(dim=(1, 2)))
        anomaly_map = torch.stack(maps).mean(dim=0)
        if tuple(anomaly_map.shape[-2:]) != size:
            anomaly_map = F.interpolate(anomaly_map, size=size, mode="bilinear", align_corners=False)
        anomaly_map = gaussian_smooth(anomaly_map, self.blur_sigma)
        return {
            "anomaly_map": anomaly_map,
            "pred_score": top_k_mean(anomaly_map, self.score_fraction),
            "uncertainty": torch.stack(errors).mean(dim=0),
        }
