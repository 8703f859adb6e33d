"""RD++ (Tien et al., "Revisiting Reverse Distillation for Anomaly Detection", CVPR 2023) as a ``model`` plugin.

    image ──> frozen teacher (3 levels) ──> multi-projection ──> OCBE ──> student decoder ──> 3 levels
    noisy image (synthetic anomaly, training only) ──> teacher ──> multi-projection  (for the SSOT,
    reconstruction and contrast losses, :mod:`baselines.rdpp.losses`)

Scoring (official ``utils/utils_test.py`` ``evaluation_multi_proj``): per level the map 1 - cos(T, S)
over channels, upsampled bilinearly (``align_corners=True``) to the mask size, summed over levels
("a" mode), smoothed with a Gaussian (sigma 4, truncated at 4 sigma as scipy's ``gaussian_filter``);
the image score is the map's maximum (``score_fraction=0``; M2AD's wrapper uses the mean of the
top 1 %: ``score_fraction=0.01``). Uncertainty: the mean over levels and pixels of
||T - S||^2 / C, the global reconstruction error of the student.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from baselines.rdpp.anomalies import AnomalySynthesizer
from baselines.rdpp.decoder import ReverseDecoder
from baselines.rdpp.ocbe import OneClassBottleneck
from baselines.rdpp.projection import MultiProjection
from pico_lab.models.base import AnomalyModel, WeightedLoss, top_k_mean
from pico_lab.models.pipeline import gaussian_smooth
from pico_lab.registry import register

MAP_REDUCTIONS = ("add", "mean", "mul")


def level_maps(teacher: Sequence[Tensor], student: Sequence[Tensor]) -> list[Tensor]:
    """1 - cos(T, S) over channels per level: (B, 1, h_l, w_l) maps, float32."""
    return [1 - F.cosine_similarity(t.float(), s.float(), dim=1).unsqueeze(1) for t, s in zip(teacher, student)]


def combine_maps(maps: Sequence[Tensor], size: tuple[int, int], reduction: str) -> Tensor:
    """Upsample each level map to ``size`` (bilinear, align_corners=True as RD/RD++) and add, average or multiply."""
    upsampled = [F.interpolate(m, size=size, mode="bilinear", align_corners=True) for m in maps]
    if reduction == "mul":
        return torch.stack(upsampled).prod(dim=0)
    total = torch.stack(upsampled).sum(dim=0)
    return total / len(upsampled) if reduction == "mean" else total


def resize_input(image: Tensor, size: int | Sequence[int] | None) -> Tensor:
    """Bilinear (antialiased) resize to the model's own input size; ``None`` keeps the datamodule's size."""
    if size is None:
        return image
    target = (int(size), int(size)) if isinstance(size, int) else tuple(int(s) for s in size)
    if tuple(image.shape[-2:]) == target:
        return image
    return F.interpolate(image, size=target, mode="bilinear", align_corners=False, antialias=True)


@register("model", "rdpp")
class RDPP(AnomalyModel):
    """Teacher pyramid, multi-projection, OCBE, reverse-distillation student; synthetic anomalies in training.

    ``backbone``: a CNN :class:`~pico_lab.backbones.base.FrozenBackbone` with 3 levels (WideResNet50-2
    layers 1-3 officially; EfficientNet-Lite0 levels 1-3 by default here). ``synthesizer``: the keyword
    arguments of the anomaly generator (:class:`~baselines.rdpp.anomalies.AnomalySynthesizer`; a plain
    mapping, so that a checkpoint's config names no unregistered class). Projection parameters
    carry ``lr_group = "projection"`` so that the official optimiser gives them their own learning
    rate (:func:`baselines.rdpp.optim.grouped_adam`). ``decoder_output_relu=None`` decides from the
    teacher: ReLU student outputs (official) when the teacher's features are non-negative (ResNets),
    linear outputs otherwise (EfficientNet), probed once on a random image.
    """

    def __init__(
        self,
        backbone: nn.Module,
        synthesizer: Mapping[str, Any] | AnomalySynthesizer | None = None,
        losses: Mapping[str, WeightedLoss] | None = None,
        ocbe_depth: int = 3,
        ocbe_width: int | None = None,
        embed_dim: int | None = None,
        decoder_depths: Sequence[int] = (3, 4, 6),
        decoder_width_ratio: float = 0.5,
        decoder_output_relu: bool | None = None,
        map_reduction: str = "add",
        blur_sigma: float = 4.0,
        score_fraction: float = 0.0,
        input_size: int | Sequence[int] | None = None,
    ) -> None:
        super().__init__(losses)
        if getattr(backbone, "kind", None) != "cnn" or len(backbone.out_channels) != 3:
            raise ValueError(
                f"RD++ needs a CNN backbone with 3 feature levels; got kind={getattr(backbone, 'kind', None)!r} "
                f"with out_channels={getattr(backbone, 'out_channels', None)} (e.g. backbone.layers=[1,2,3])"
            )
        if map_reduction not in MAP_REDUCTIONS:
            raise ValueError(f"rdpp map_reduction={map_reduction!r}; expected one of {list(MAP_REDUCTIONS)}")
        channels = list(backbone.out_channels)
        self.backbone = backbone
        if decoder_output_relu is None:  # ReLU outputs only if the teacher's features are non-negative
            with torch.no_grad():
                probe = backbone(torch.rand(2, 3, 64, 64, generator=torch.Generator().manual_seed(0)))
            decoder_output_relu = all(bool((f >= 0).all()) for f in probe)
        if not isinstance(synthesizer, AnomalySynthesizer):
            synthesizer = AnomalySynthesizer(**dict(synthesizer or {}))
        self.synthesizer = synthesizer
        self.projection = MultiProjection(channels)
        self.ocbe = OneClassBottleneck(channels, ocbe_depth, ocbe_width, embed_dim)
        self.decoder = ReverseDecoder(
            self.ocbe.embed_dim, channels, decoder_depths, decoder_width_ratio, decoder_output_relu
        )
        for p in self.projection.parameters():
            p.lr_group = "projection"
        self.map_reduction, self.blur_sigma, self.score_fraction = (
            map_reduction,
            float(blur_sigma),
            float(score_fraction),
        )
        self.input_size = input_size

    def teacher(self, image: Tensor) -> list[Tensor]:
        with torch.no_grad():
            return self.backbone(image)

    def forward(self, batch: dict) -> dict[str, Tensor]:
        image = resize_input(batch["image"], self.input_size)
        outputs: dict = {}
        if self.training:  # clean and corrupted images through the teacher and projection in one batch
            noisy, outputs["noise_mask"] = self.synthesizer(image)
            both = self.teacher(torch.cat([image, noisy]))
            teacher, outputs["teacher_noisy"] = [f[: len(image)] for f in both], [f[len(image) :] for f in both]
            projected_both = self.projection(both)
            projected = [f[: len(image)] for f in projected_both]
            outputs["projected_noisy"] = [f[len(image) :] for f in projected_both]
        else:
            teacher = self.teacher(image)
            projected = self.projection(teacher)
        outputs["teacher"] = teacher
        outputs["projected"] = projected
        outputs["student"] = self.decoder(self.ocbe(projected), [tuple(f.shape[-2:]) for f in teacher])
        return outputs

    def validation_losses(self, batch: dict, step: int) -> dict[str, Tensor]:
        """None: RD++'s objective needs the training forward's synthetic anomalies and noisy projections."""
        return {}

    def predict(self, batch: dict) -> dict[str, Tensor]:
        outputs = self(batch)
        teacher, student = outputs["teacher"], outputs["student"]
        size = tuple(batch["mask"].shape[-2:]) if "mask" in batch else tuple(batch["image"].shape[-2:])
        anomaly_map = gaussian_smooth(
            combine_maps(level_maps(teacher, student), size, self.map_reduction), self.blur_sigma
        )
        if self.score_fraction > 0:
            score = top_k_mean(anomaly_map, self.score_fraction)
        else:
            score = anomaly_map.flatten(1).amax(dim=1)
        errors = [(t.float() - s.float()).pow(2).mean(dim=(1, 2, 3)) for t, s in zip(teacher, student)]
        return {"anomaly_map": anomaly_map, "pred_score": score, "uncertainty": torch.stack(errors).mean(dim=0)}
