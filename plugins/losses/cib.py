"""CIB — conditional information bottleneck, L = -I(z; s) + beta * I(z; c) (paper §3.1, Theorem 1).

The paper does not say how either term is estimated. Here:
- I(z; c), c = (view, illumination), is bounded adversarially (Ganin & Lempitsky 2015): a small
  classifier predicts c from the token-pooled bottleneck output z through a gradient-reversal layer.
  The classifier minimises its cross-entropy; the reversed gradient makes the bottleneck remove
  condition information. The loss value reported is the classifier's cross-entropy.
- -I(z; s) is carried by the model's reconstruction loss (e.g. ``global_cosine_hm``), which must
  keep enough of z to rebuild the encoder features; this plugin adds no separate term for it.
Condition labels come from the batch's ``view`` ("A030" -> 30 degrees -> index 30 // view_step)
and ``illumination`` ("I07" -> index 6) fields.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pico_lab.models.base import WeightedLoss
from pico_lab.registry import register


class _GradientReversal(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: Tensor, scale: float) -> Tensor:
        ctx.scale = scale
        return x.view_as(x)

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor, None]:
        return -ctx.scale * grad, None


def condition_labels(batch: dict, num_views: int, view_step: int, num_illuminations: int) -> tuple[Tensor, Tensor]:
    try:
        views = [int(v[1:]) // view_step for v in batch["view"]]
        lights = [int(i[1:]) - 1 for i in batch["illumination"]]
    except (ValueError, TypeError) as err:
        raise ValueError(
            f"cib: cannot parse view/illumination labels {batch['view'][:3]}, {batch['illumination'][:3]}"
            " (expected 'A030' and 'I07' style names)"
        ) from err
    if max(views) >= num_views or max(lights) >= num_illuminations or min(lights) < 0:
        raise ValueError(
            f"cib: condition label out of range (views < {num_views}, illuminations < {num_illuminations})"
        )
    return torch.tensor(views), torch.tensor(lights)


@register("loss", "cib")
class ConditionalInformationBottleneck(WeightedLoss):
    """``weight`` is beta. Reads ``outputs['latent']`` (B, N, C)."""

    def __init__(
        self,
        weight: float = 0.1,
        dim: int = 384,
        hidden: int = 256,
        num_views: int = 12,
        view_step: int = 30,
        num_illuminations: int = 10,
        reversal_scale: float = 1.0,
    ) -> None:
        super().__init__(weight)
        self.num_views, self.view_step, self.num_illuminations = num_views, view_step, num_illuminations
        self.reversal_scale = reversal_scale
        self.classifier = nn.Sequential(
            nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, num_views + num_illuminations)
        )

    def forward(self, outputs: dict, batch: dict, step: int) -> Tensor:
        z = outputs["latent"].float().mean(dim=1)
        views, lights = condition_labels(batch, self.num_views, self.view_step, self.num_illuminations)
        logits = self.classifier(_GradientReversal.apply(z, self.reversal_scale))
        view_logits, light_logits = logits.split([self.num_views, self.num_illuminations], dim=1)
        return F.cross_entropy(view_logits, views.to(z.device)) + F.cross_entropy(light_logits, lights.to(z.device))
