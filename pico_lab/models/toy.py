"""A tiny convolutional autoencoder: the smoke-test model (and the test fixture)."""

from __future__ import annotations

from collections.abc import Mapping

import torch.nn.functional as F
from torch import Tensor, nn

from pico_lab.models.base import AnomalyModel, WeightedLoss, top_k_mean
from pico_lab.registry import register


@register("loss", "mse")
class ReconstructionMSE(WeightedLoss):
    """Mean squared error between ``outputs['input']`` and ``outputs['reconstruction']``."""

    def forward(self, outputs: dict[str, Tensor], batch: dict, step: int) -> Tensor:
        return F.mse_loss(outputs["reconstruction"], outputs["input"])


@register("model", "toy")
class ToyAutoencoder(AnomalyModel):
    """Conv encoder (two stride-2 convs) and decoder; map = per-pixel squared error."""

    def __init__(
        self,
        width: int = 8,
        score_fraction: float = 0.01,
        photometric: nn.Module | None = None,
        losses: Mapping[str, WeightedLoss] | None = None,
    ) -> None:
        super().__init__(losses)
        self.score_fraction = score_fraction
        self.photometric = photometric if photometric is not None else nn.Identity()
        self.encoder = nn.Sequential(
            nn.Conv2d(3, width, 3, stride=2, padding=1), nn.ReLU(), nn.Conv2d(width, width, 3, stride=2, padding=1)
        )
        self.decoder = nn.Sequential(
            nn.ConvTranspose2d(width, width, 4, stride=2, padding=1),
            nn.ReLU(),
            nn.ConvTranspose2d(width, 3, 4, stride=2, padding=1),
            nn.Sigmoid(),
        )

    def forward(self, batch: dict) -> dict[str, Tensor]:
        image = self.photometric(batch["image"])
        return {"input": image, "reconstruction": self.decoder(self.encoder(image))}

    def predict(self, batch: dict) -> dict[str, Tensor]:
        outputs = self(batch)
        error = (outputs["input"] - outputs["reconstruction"]).pow(2).mean(dim=1, keepdim=True)
        return {
            "anomaly_map": error,
            "pred_score": top_k_mean(error, self.score_fraction),
            "uncertainty": error.flatten(1).mean(dim=1),
        }
