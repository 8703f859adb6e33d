"""The canonicalization pipeline shared by PiCo and Dinomaly (paper §3, Fig. 3).

    image -> Stage I photometric -> frozen encoder (layers fused by mean) -> Stage II bottleneck
          -> Stage III decoder (8 blocks) -> scorer

Scorer (Dinomaly's ``cal_anomaly_maps``): per fused layer group g, the map 1 - cos(e_g, d_g) per token;
maps are averaged over groups, upsampled as the official code does (:func:`tokens_to_pixels`), smoothed with a
Gaussian (sigma 4, kernel 2*int(4 sigma + 0.5) + 1) and scored by the mean of their top 1 % pixels.
Uncertainty U (paper §3.6: squared L2 reconstruction error) is the mean over tokens and groups of
||e_g - d_g||^2 / C: a global familiarity signal, kept apart from the local anomaly score.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pico_lab.backbones.cache import FeatureCache, cache_key
from pico_lab.data.batch_pairs import with_partners
from pico_lab.models.base import AnomalyModel, WeightedLoss, top_k_mean
from pico_lab.registry import register

log = logging.getLogger(__name__)


@functools.lru_cache(maxsize=16)
def blur_matrix(size: int, sigma: float) -> Tensor:
    """(size, size) operator of a 1-D Gaussian (radius round(4 sigma), as Dinomaly's and torchvision's
    kernel) with reflect padding folded in: ``blur_matrix(H) @ m @ blur_matrix(W).T`` equals
    ``torchvision.transforms.functional.gaussian_blur`` with kernel 2 radius + 1, ~30x faster on CPU."""
    radius = int(4 * sigma + 0.5)
    offsets = torch.arange(-radius, radius + 1, dtype=torch.float64)
    weights = torch.exp(-0.5 * (offsets / sigma) ** 2)
    weights /= weights.sum()
    cols = torch.arange(size).unsqueeze(1) + torch.arange(-radius, radius + 1)
    while bool(((cols < 0) | (cols > size - 1)).any()):  # reflect (edge pixel not repeated) until inside
        cols = torch.where(cols < 0, -cols, cols)
        cols = torch.where(cols > size - 1, 2 * (size - 1) - cols, cols)
    matrix = torch.zeros(size, size, dtype=torch.float64)
    matrix.scatter_add_(1, cols, weights.expand(size, -1).contiguous())
    return matrix.float()


def gaussian_smooth(maps: Tensor, sigma: float) -> Tensor:
    """Gaussian blur of (..., H, W) maps in float32 (outside autocast), as two matrix products."""
    if sigma <= 0:
        return maps
    rows = blur_matrix(maps.shape[-2], float(sigma)).to(maps.device)
    cols = blur_matrix(maps.shape[-1], float(sigma)).to(maps.device)
    with torch.autocast(device_type=maps.device.type, enabled=False):
        return rows @ maps.float() @ cols.T


def tokens_to_pixels(token_map: Tensor, input_size: Sequence[int], size: Sequence[int]) -> Tensor:
    """(B, 1, h, w) token map -> (B, 1, *size) pixel map, Dinomaly's geometry (``cal_anomaly_maps``): bilinear with
    ``align_corners=True`` to the encoder's input size (corner tokens on the corner pixels), then bilinear to
    ``size`` (M2AD's resize to the mask). Bilinear resizing is linear, so averaging the groups' token maps first
    gives the official mean of upsampled maps. On PiCo-Sim this geometry gave +2.1 AUPRO over one bilinear
    ``align_corners=False`` resize straight to the mask size, on the same Dinomaly weights (README)."""
    pixels = F.interpolate(token_map, size=tuple(input_size), mode="bilinear", align_corners=True)
    if tuple(pixels.shape[-2:]) == tuple(size):
        return pixels
    return F.interpolate(pixels, size=tuple(size), mode="bilinear", align_corners=False)


def fuse(features: Sequence[Tensor], groups: Sequence[Sequence[int]]) -> list[Tensor]:
    """Mean of the listed layers for each group (Dinomaly's ``fuse_feature``)."""
    return [torch.stack([features[i] for i in group]).mean(dim=0) for group in groups]


class FusedEncoder(nn.Module):
    """The frozen encoder followed by layer fusion: returns ``[bottleneck input, *group means]``.

    This is what the feature cache stores: fused tokens instead of every layer (ViT-S at 224 px:
    3 x 256 x 384 values per image instead of 8 x ...). When the groups partition all layers into
    equal sizes (Dinomaly's [[0..3], [4..7]]), the bottleneck input — the mean of all layers — is
    the mean of the group means and is not stored.
    """

    def __init__(self, backbone: nn.Module, groups: Sequence[Sequence[int]]) -> None:
        super().__init__()
        self.backbone = backbone
        self.groups = [list(g) for g in groups]
        n = len(backbone.out_channels)
        sizes = {len(g) for g in self.groups}
        self.derive_input = sorted(i for g in self.groups for i in g) == list(range(n)) and len(sizes) == 1
        # Attributes the feature cache uses to name its namespace.
        self.name = f"{getattr(backbone, 'name', type(backbone).__name__)}-fused"
        self.layers = [self.groups, getattr(backbone, "layers", None)]
        self.precision = getattr(backbone, "precision", "fp32")

    def forward(self, x: Tensor) -> list[Tensor]:
        features = self.backbone(x)
        groups = fuse(features, self.groups)
        return groups if self.derive_input else [torch.stack(features).mean(dim=0), *groups]

    def split(self, fused: list[Tensor]) -> tuple[Tensor, list[Tensor]]:
        """(bottleneck input, group means) from :meth:`forward`'s (possibly cached) output."""
        if self.derive_input:
            return torch.stack(fused).mean(dim=0), fused
        return fused[0], fused[1:]


class _Mapped:
    """A re-iterable view of a data loader with ``fn`` applied to each batch."""

    def __init__(self, batches, fn) -> None:
        self.batches, self.fn = batches, fn

    def __iter__(self):
        return (self.fn(b) for b in self.batches)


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
        cache_storage: str = "file",
        input_size: int | None = 224,
    ) -> None:
        super().__init__(losses)
        self.input_size = input_size
        self.photometric = photometric if photometric is not None else nn.Identity()
        self.encoder_groups = [list(g) for g in encoder_groups]
        self.encoder = FusedEncoder(backbone, self.encoder_groups)
        self.bottleneck = bottleneck
        self.decoder = decoder
        self.decoder_groups = [list(g) for g in decoder_groups]
        self.score_fraction = score_fraction
        self.blur_sigma = blur_sigma
        self.use_feature_cache = feature_cache
        self.cache_storage = cache_storage
        self._check_shapes()
        self._cache: FeatureCache | None = None

    @property
    def backbone(self) -> nn.Module:
        return self.encoder.backbone

    # -- construction-time checks ------------------------------------------------------------------
    def _check_shapes(self) -> None:
        widths = list(self.backbone.out_channels)
        n_layers = len(widths)
        for name, groups, n in (
            ("encoder_groups", self.encoder_groups, n_layers),
            ("decoder_groups", self.decoder_groups, len(getattr(self.decoder, "blocks", []))),
        ):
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
                raise ValueError(
                    f"bottleneck does not accept encoder tokens of shape {tuple(probe.shape)}: {err}"
                ) from err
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
            stage.pretrain(_Mapped(train_batches, with_partners))

    def encode(self, x_norm: Tensor, keys: Sequence[str] | None) -> tuple[Tensor, list[Tensor]]:
        """(bottleneck input, encoder group means); cached for training images when Stage I is frozen."""
        cacheable = self.use_feature_cache and self.training and keys is not None and not self.photometric_trainable
        if not cacheable:
            return self.encoder.split(self.encoder(x_norm))
        if self._cache is None:
            stage_state = {k: v.tolist() for k, v in self.photometric.state_dict().items()}
            self._cache = FeatureCache(self.encoder, storage=self.cache_storage, key=cache_key(stage_state))
        return self.encoder.split(self._cache(x_norm, list(keys)))

    def forward(self, batch: dict) -> dict[str, Tensor]:
        image = batch["image"]
        if self.input_size and tuple(image.shape[-2:]) != (self.input_size, self.input_size):
            # The encoder's input size (224 = 16 x 16 patches of 14) whatever size the data has
            # (256 on M2AD / PiCo-Sim, as the paper's protocol); maps go back to the mask size.
            image = F.interpolate(
                image, size=(self.input_size, self.input_size), mode="bilinear", antialias=True, align_corners=False
            )
        outputs: dict = {"image": image}
        if hasattr(self.photometric, "decompose"):
            outputs["illumination"], x_norm = self.photometric.decompose(image)
        else:
            x_norm = self.photometric(image)
        outputs["x_norm"] = x_norm
        fused, encoder_groups = self.encode(x_norm, batch.get("path"))
        latent = self.bottleneck(fused)
        decoded = self.decoder(latent)
        outputs["latent"] = latent
        outputs["encoder_groups"] = encoder_groups
        outputs["decoder_groups"] = fuse(decoded, self.decoder_groups)
        outputs["grid"] = self.backbone.grid(*image.shape[-2:])
        return outputs

    # -- scoring -----------------------------------------------------------------------------------
    def release_feature_cache(self) -> None:
        """Drop cached training features (PiCo-Sim small: ~0.9 GB); the next training step rebuilds them."""
        if self._cache is not None:
            self._cache.clear()
            self._cache = None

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
        anomaly_map = gaussian_smooth(tokens_to_pixels(token_map, outputs["image"].shape[-2:], size), self.blur_sigma)
        return {
            "anomaly_map": anomaly_map,
            "pred_score": top_k_mean(anomaly_map, self.score_fraction),
            "uncertainty": torch.stack(errors).mean(dim=0),
        }
