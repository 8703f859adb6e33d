"""MSFlow (Zhou et al., TNNLS 2024) as a ``model`` plugin: frozen CNN pyramid -> parallel flows -> fusion flow.

Forward (official ``train.py`` ``model_forward``): each of the 3 teacher levels is average-pooled
(3x3, stride 2, padding 1), passed through its parallel flow conditioned on a positional encoding,
then all levels through the fusion flow. Outputs ``z`` (per-level latents) and ``log_jac`` (parallel +
fusion log-determinants) for the NLL loss (:mod:`baselines.msflow.losses`).

Post-processing (official ``post_process.py``), per image: log p_l = -1/2 mean_c z_l^2 per pixel;
"mul" map = 1 - exp(S - max S) with S = sum_l upsample(log p_l); "add" map = max(P) - P with
P = sum_l upsample(exp(log p_l - max log p_l)) (upsampling bilinear, ``align_corners=True``, to the mask
size). Both maps are smoothed with M2AD's Gaussian (sigma 4, as every method here; the official code has
no smoothing). Score = mean of the top 3 % of the "mul" map; the official code localises with the "add" map
(``anomaly_map_mode``). Uncertainty: the negative log-likelihood per feature dimension,
(sum_l 1/2 |z_l|^2 - log|det J|) / D, a global likelihood error.

The pooled features are standardised per channel with statistics of the training images
(:mod:`baselines.msflow.standardize`, fitted in :meth:`MSFlow.prepare` before the first step).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from baselines.msflow.flows import fusion_flow, parallel_flow, positional_encoding_2d
from baselines.msflow.standardize import ChannelStandardizer
from baselines.rdpp.model import resize_input
from pico_lab.data.batch_pairs import with_partners
from pico_lab.models.base import AnomalyModel, WeightedLoss, top_k_mean
from pico_lab.models.pipeline import gaussian_smooth
from pico_lab.registry import register

MAP_MODES = ("add", "mul")
POOLS = ("avg", "max", "none")


def upsample(maps: Tensor, size: tuple[int, int]) -> Tensor:
    return F.interpolate(maps.unsqueeze(1), size=size, mode="bilinear", align_corners=True)


def per_image_max(maps: Tensor) -> Tensor:
    return maps.flatten(1).amax(dim=1).view(-1, *([1] * (maps.ndim - 1)))


def msflow_maps(log_p: Sequence[Tensor], size: tuple[int, int]) -> dict[str, Tensor]:
    """The official "add" and "mul" anomaly maps (B, 1, H, W) from per-level log-likelihood maps (B, h, w)."""
    total = sum(upsample(lp, size) for lp in log_p)
    mul = 1.0 - torch.exp(total - per_image_max(total))
    prob = sum(upsample(torch.exp(lp - per_image_max(lp)), size) for lp in log_p)
    return {"add": per_image_max(prob) - prob, "mul": mul}


@register("model", "msflow")
class MSFlow(AnomalyModel):
    """Parallel flows (``parallel_blocks`` AllInOne couplings per level) + fusion flow on a frozen CNN pyramid.

    ``precision="fp32"`` keeps the flows in float32 even under a bf16-mixed trainer (log-determinants
    and exponentials are not bf16-safe); the frozen backbone keeps its own precision.
    """

    def __init__(
        self,
        backbone: nn.Module,
        losses: Mapping[str, WeightedLoss] | None = None,
        parallel_blocks: Sequence[int] = (2, 5, 8),
        condition_channels: int = 64,
        clamp: float = 1.9,
        pool: str = "avg",
        score_fraction: float = 0.03,
        anomaly_map_mode: str = "add",
        precision: str = "fp32",
        input_size: int | Sequence[int] | None = None,
        blur_sigma: float = 4.0,
        standardize: bool = True,
        standardize_batches: int | None = 32,
    ) -> None:
        super().__init__(losses)
        if getattr(backbone, "kind", None) != "cnn":
            raise ValueError(
                f"MSFlow needs a CNN backbone (feature maps); got kind={getattr(backbone, 'kind', None)!r}"
            )
        channels = list(backbone.out_channels)
        if len(parallel_blocks) != len(channels):
            raise ValueError(
                f"msflow parallel_blocks {list(parallel_blocks)} needs one entry per backbone level {channels}"
            )
        if anomaly_map_mode not in MAP_MODES or pool not in POOLS or precision not in ("fp32", "bf16"):
            raise ValueError(
                f"msflow: anomaly_map_mode={anomaly_map_mode!r} (one of {MAP_MODES}), pool={pool!r} (one of {POOLS}), "
                f"precision={precision!r} (fp32 | bf16)"
            )
        self.backbone = backbone
        self.parallel_flows = nn.ModuleList(
            parallel_flow(c, condition_channels, n, clamp) for c, n in zip(channels, parallel_blocks)
        )
        self.fusion_flow = fusion_flow(channels, clamp)
        self.condition_channels = int(condition_channels)
        self.pool = {"avg": nn.AvgPool2d(3, 2, 1), "max": nn.MaxPool2d(3, 2, 1), "none": nn.Identity()}[pool]
        self.score_fraction, self.anomaly_map_mode = float(score_fraction), anomaly_map_mode
        self.precision, self.input_size = precision, input_size
        self.blur_sigma, self.standardize_batches = float(blur_sigma), standardize_batches
        self.standardizer = ChannelStandardizer(channels) if standardize else None

    def features(self, batch: dict) -> list[Tensor]:
        """The frozen backbone's pooled levels (B, C_l, h_l, w_l), before standardisation."""
        image = resize_input(batch["image"], self.input_size)
        with torch.no_grad():
            return [self.pool(f) for f in self.backbone(image)]

    def prepare(self, train_batches) -> None:
        """Fit the input standardisation once, on the first ``standardize_batches`` training batches
        (partners included; ``None``: the whole split). A resumed run keeps the checkpoint's statistics."""
        if self.standardizer is None or bool(self.standardizer.fitted):
            return
        was_training = self.training
        self.eval()

        def levels():
            for i, batch in enumerate(train_batches):
                if self.standardize_batches is not None and i >= self.standardize_batches:
                    break
                yield self.features(with_partners(batch))

        self.standardizer.fit(levels())
        self.train(was_training)

    def forward(self, batch: dict) -> dict[str, Tensor]:
        features = self.features(batch)
        image = batch["image"]
        if self.standardizer is not None:
            features = self.standardizer(features)
        with torch.autocast(image.device.type, dtype=torch.bfloat16, enabled=self.precision == "bf16"):
            latents, log_jac = [], torch.zeros(image.shape[0], device=image.device)
            for feature, flow in zip(features, self.parallel_flows):
                b, _, h, w = feature.shape
                condition = positional_encoding_2d(self.condition_channels, h, w).to(feature).expand(b, -1, -1, -1)
                z, jac = flow(feature, c=[condition])
                latents.append(z)
                log_jac = log_jac + jac
            fused, fusion_jac = self.fusion_flow(latents)
        return {"z": [z.float() for z in fused], "log_jac": (log_jac + fusion_jac).float()}

    def predict(self, batch: dict) -> dict[str, Tensor]:
        outputs = self(batch)
        size = tuple(batch["mask"].shape[-2:]) if "mask" in batch else tuple(batch["image"].shape[-2:])
        log_p = [-0.5 * z.pow(2).mean(dim=1) for z in outputs["z"]]
        maps = {mode: gaussian_smooth(m, self.blur_sigma) for mode, m in msflow_maps(log_p, size).items()}
        half_sq = sum(0.5 * z.pow(2).flatten(1).sum(dim=1) for z in outputs["z"])
        dims = sum(z[0].numel() for z in outputs["z"])
        return {
            "anomaly_map": maps[self.anomaly_map_mode],
            "pred_score": top_k_mean(maps["mul"], self.score_fraction),
            "uncertainty": (half_sq - outputs["log_jac"]) / dims,
        }
