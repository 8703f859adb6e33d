"""MSFlow's training loss (official ``train.py`` ``train_meta_epoch``): the flow's negative log-likelihood.

loss = mean_b [ sum_l 1/2 |z_l|^2 - log|det J| ] (standard-normal prior, constants dropped), with z the
fused latents and log|det J| the parallel + fusion log-determinants. ``per_dimension=True`` divides by
the number of latent dimensions (bits-per-dim style; the official loss is not divided).
"""

from __future__ import annotations

from torch import Tensor

from pico_lab.models.base import WeightedLoss
from pico_lab.registry import register


@register("loss", "msflow_nll")
class FlowNLL(WeightedLoss):
    """Reads ``outputs['z']`` (list of (B, C, h, w)) and ``outputs['log_jac']`` (B,)."""

    def __init__(self, weight: float = 1.0, per_dimension: bool = False) -> None:
        super().__init__(weight)
        self.per_dimension = per_dimension

    def forward(self, outputs: dict, batch: dict, step: int) -> Tensor:
        half_sq = sum(0.5 * z.float().pow(2).flatten(1).sum(dim=1) for z in outputs["z"])
        nll = half_sq - outputs["log_jac"].float()
        if self.per_dimension:
            nll = nll / sum(z[0].numel() for z in outputs["z"])
        return nll.mean()
