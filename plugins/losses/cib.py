"""CIB — conditional information bottleneck, L = -I(z; s) + beta * I(z; c) (paper §3.1, Theorem 1).

The paper does not say how either term is estimated. Here:
- I(z; c), c = (view, illumination), is bounded adversarially by a small classifier that predicts c from the
  token-pooled bottleneck output z. With balanced conditions, I(z; c) = H(c) - H(c | z) and the classifier's
  cross-entropy bounds H(c | z) from above, so z holds no condition information the classifier can use when its
  prediction is the uniform one. Two terms, each moving one side only:
  * the classifier fits c on a detached z (its cross-entropy; no gradient reaches the model);
  * the model makes that classifier's prediction uniform: KL(uniform || p(c | z)) = -mean_k log p_k - log K, with
    the classifier's weights held fixed (the "confusion" objective of Tzeng et al., ICCV 2015, Eq. 3). It is
    >= 0 and 0 at chance.
  A gradient-reversal layer (Ganin & Lempitsky 2015), which lets the model maximise the classifier's
  cross-entropy instead, has no optimum at chance: beyond H(c) a confidently *wrong* classifier still reads c from
  z. In PiCo's ablation (e) it ran away: the classifier's cross-entropy rose from 3.8 (step 10) to 258 (step 160)
  while the reconstruction loss climbed back from 0.33 (step 40) to 0.80 (step 170; (d) there: 0.18)
  (``outputs/reference/archive/cib_gradient_reversal/``).
- -I(z; s) is carried by the model's reconstruction loss (e.g. ``global_cosine_hm``), which must keep enough of z to
  rebuild the encoder features; this plugin adds no separate term for it.
Condition labels come from the batch's ``view`` ("A030" -> 30 degrees -> index 30 // view_step) and
``illumination`` ("I07" -> index 6) fields. The value returned is the classifier's cross-entropy plus
``confusion_weight`` times the model's KL term, before ``weight`` (beta).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pico_lab.models.base import WeightedLoss
from pico_lab.registry import register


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


def kl_from_uniform(logits: Tensor) -> Tensor:
    """Mean over the batch of KL(uniform || softmax(logits)) = -mean_k log p_k - log K (>= 0, 0 at uniform)."""
    return (-F.log_softmax(logits, dim=1).mean(dim=1) - math.log(logits.shape[1])).mean()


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
        confusion_weight: float = 1.0,
    ) -> None:
        super().__init__(weight)
        self.num_views, self.view_step, self.num_illuminations = num_views, view_step, num_illuminations
        self.confusion_weight = confusion_weight
        self.classifier = nn.Sequential(
            nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, num_views + num_illuminations)
        )

    def _split(self, logits: Tensor) -> tuple[Tensor, Tensor]:
        return logits.split([self.num_views, self.num_illuminations], dim=1)

    def forward(self, outputs: dict, batch: dict, step: int) -> Tensor:
        z = outputs["latent"].float().mean(dim=1)
        views, lights = condition_labels(batch, self.num_views, self.view_step, self.num_illuminations)
        view_logits, light_logits = self._split(self.classifier(z.detach()))
        fit = F.cross_entropy(view_logits, views.to(z.device)) + F.cross_entropy(light_logits, lights.to(z.device))
        fixed = {name: p.detach() for name, p in self.classifier.named_parameters()}
        view_logits, light_logits = self._split(torch.func.functional_call(self.classifier, fixed, (z,)))
        confusion = kl_from_uniform(view_logits) + kl_from_uniform(light_logits)
        return fit + self.confusion_weight * confusion
