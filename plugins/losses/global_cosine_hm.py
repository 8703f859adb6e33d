"""Dinomaly's global cosine loss with hard mining (``global_cosine_hm_percent`` in
guojiajeremy/Dinomaly, ``utils.py``).

Per fused layer group: loss = mean_b [1 - cos(flatten(e_b), flatten(d_b))], the cosine taken over the
whole flattened feature map of each sample (not per point). Hard mining: points whose own distance
1 - cos(e, d) is below the p-quantile of the batch are "easy"; their gradient is multiplied by
``easy_factor`` (0.1). p ramps linearly from 0 to ``p_final`` (0.9) over the first ``ramp_fraction`` of the
run: officially 1,000 of 10,000 iterations, so 0.1 (the LightningModule sets the run's ``schedule_steps``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from pico_lab.models.base import WeightedLoss
from pico_lab.models.schedules import fraction_to_steps
from pico_lab.registry import register


def _scale_grad(grad: Tensor, easy: Tensor, factor: float) -> Tensor:
    return torch.where(easy, grad * factor, grad)


@register("loss", "global_cosine_hm")
class GlobalCosineHardMining(WeightedLoss):
    """Reads ``outputs['encoder_groups']`` and ``outputs['decoder_groups']``: lists of (B, N, C)."""

    def __init__(self, weight: float = 1.0, p_final: float = 0.9, ramp_fraction: float = 0.1, easy_factor: float = 0.1):
        super().__init__(weight)
        self.p_final, self.ramp_fraction, self.easy_factor = p_final, ramp_fraction, easy_factor

    def ramp_steps(self) -> int:
        if self.schedule_steps is None:
            raise ValueError(
                "global_cosine_hm: ramp_fraction is a fraction of the run; call model.set_schedule_steps(steps) "
                "first (the LightningModule does this before training)"
            )
        return fraction_to_steps(self.ramp_fraction, self.schedule_steps)

    def p_at(self, step: int) -> float:
        if step <= 0:
            return 0.0
        ramp = self.ramp_steps()
        return self.p_final if ramp == 0 else min(self.p_final * step / ramp, self.p_final)

    def forward(self, outputs: dict, batch: dict, step: int) -> Tensor:
        p = self.p_at(step)
        total = 0.0
        for enc, dec in zip(outputs["encoder_groups"], outputs["decoder_groups"]):
            enc = enc.detach().float()
            dec = dec.float()
            total = total + (1 - F.cosine_similarity(enc.flatten(1), dec.flatten(1), dim=1)).mean()
            if p > 0 and dec.requires_grad:
                with torch.no_grad():
                    point = 1 - F.cosine_similarity(enc, dec, dim=-1)  # (B, N)
                    k = max(1, int(point.numel() * (1 - p)))
                    threshold = point.flatten().topk(k).values[-1]
                    easy = (point < threshold).unsqueeze(-1)
                dec.register_hook(lambda g, easy=easy: _scale_grad(g, easy, self.easy_factor))
        return total / len(outputs["encoder_groups"])
