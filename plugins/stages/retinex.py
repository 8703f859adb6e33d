"""Stage I: photometric canonicalization x_norm = I ⊘ (f_phi(I) + eps) (paper §3.2, eq. 3).

f_phi predicts a smooth, positive, colour illumination field L: the image is average-pooled to a
``grid`` x ``grid`` map, passed through a small CNN, mapped to (0, inf) by softplus and upsampled
bilinearly, so L cannot carry texture finer than 1/``grid`` of the image. The grid is fixed, not the
pooling factor, so that f_phi sees the same scale at any input size (pre-training runs at
``pretrain_size`` px, the pipeline at its encoder size). L's scale is not learned: per image, mean(L) =
mean(I) / ``exposure`` (``exposure`` is by default the mean intensity of the pre-training images,
kept in the state dict), so a flat L is a global gain that brings every image to the training
images' mean brightness, and the R ⊙ L scale ambiguity is removed by construction (a learned scale
collapsed to L -> inf, R -> 0). x_norm = clamp(I / L, 0, 1) stays finite for black, white and
saturated images. The stage is either pre-trained alone on the training images
with :class:`plugins.losses.retinex.RetinexLoss` and then frozen (default; the encoder feature cache
then applies), or trained jointly with the rest of the model (``frozen=false`` plus the ``retinex``
loss in the model's losses).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pico_lab.registry import register
from plugins.losses.retinex import RetinexLoss

log = logging.getLogger(__name__)


@register("stage", "retinex")
class RetinexStage(nn.Module):
    def __init__(
        self,
        grid: int = 28,
        width: int = 32,
        eps: float = 1e-3,
        exposure: float | None = None,
        frozen: bool = True,
        pretrain_steps: int = 100,
        pretrain_lr: float = 3e-3,
        pretrain_size: int | None = 128,
        loss: RetinexLoss | None = None,
    ) -> None:
        super().__init__()
        self.grid, self.eps, self.frozen = grid, eps, frozen
        self.pretrain_steps, self.pretrain_lr, self.pretrain_size = pretrain_steps, pretrain_lr, pretrain_size
        self.loss = loss if loss is not None else RetinexLoss()
        self.net = nn.Sequential(
            nn.Conv2d(3, width, 3, padding=1),
            nn.GELU(),
            nn.Conv2d(width, width, 3, padding=2, dilation=2),
            nn.GELU(),
            nn.Conv2d(width, width, 3, padding=4, dilation=4),
            nn.GELU(),
            nn.Conv2d(width, 3, 1),
        )
        nn.init.zeros_(self.net[-1].weight)
        nn.init.constant_(self.net[-1].bias, 0.5413)  # softplus(0.5413) = 1: start from a flat L
        self.register_buffer("pretrained", torch.tensor(False))
        # Mean of x_norm. None: the running mean intensity of the pre-training images (0.5 before).
        self.fit_exposure = exposure is None
        self.register_buffer("exposure", torch.tensor(0.5 if exposure is None else float(exposure)))
        if frozen:
            self.requires_grad_(False)

    @property
    def trainable(self) -> bool:
        return not self.frozen

    def illumination(self, image: Tensor) -> Tensor:
        h, w = image.shape[-2:]
        small = F.adaptive_avg_pool2d(image, self.grid)
        return F.interpolate(F.softplus(self.net(small)), size=(h, w), mode="bilinear", align_corners=False)

    def decompose(self, image: Tensor) -> tuple[Tensor, Tensor]:
        """(L, R): L = f_phi(I) scaled to mean(I) / exposure, plus eps; R = clamp(I / L, 0, 1)."""
        image = image.float()
        field = self.illumination(image)
        dims = (1, 2, 3)
        gain = image.mean(dim=dims, keepdim=True) / (self.exposure * field.mean(dim=dims, keepdim=True))
        light = field * gain + self.eps
        return light, (image / light).clamp(0.0, 1.0)

    def forward(self, image: Tensor) -> Tensor:
        return self.decompose(image)[1]

    def pretrain(self, batches: Iterable[dict]) -> dict[str, float]:
        """Fit f_phi alone for ``pretrain_steps`` on training batches, then freeze (if ``frozen``)."""
        self.requires_grad_(True)
        self.train()
        optimizer = torch.optim.AdamW(self.net.parameters(), lr=self.pretrain_lr)
        step, last, seen = 0, {}, 0
        while step < self.pretrain_steps:
            before = step
            for batch in batches:
                image = batch["image"].float()
                if self.pretrain_size and image.shape[-1] > self.pretrain_size:
                    # L lives on a fixed grid, so fitting it at reduced size transfers to any size and is cheaper.
                    image = F.interpolate(image, size=(self.pretrain_size, self.pretrain_size), mode="area")
                if self.fit_exposure:  # running mean intensity of the images seen so far
                    seen += len(image)
                    self.exposure.add_((image.mean() - self.exposure) * len(image) / seen)
                light, reflectance = self.decompose(image)
                terms = self.loss.terms(image, light, reflectance, batch)
                loss = self.loss.combine(terms)
                if not torch.isfinite(loss):
                    raise FloatingPointError(f"retinex pretraining loss is {loss.item()} at step {step}")
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                last = {k: float(v.detach()) for k, v in terms.items()}
                step += 1
                if step % 25 == 0 or step == self.pretrain_steps:
                    log.info(
                        "Stage I pre-training step %d/%d: loss %.4f", step, self.pretrain_steps, float(loss.detach())
                    )
                if step >= self.pretrain_steps:
                    break
            if step == before:
                raise ValueError("retinex pretraining got no training batches")
        self.pretrained.fill_(True)
        if self.frozen:
            self.requires_grad_(False)
            self.eval()
        log.info(
            "Stage I pretrained for %d steps (exposure %.3f): %s",
            step,
            float(self.exposure),
            {k: round(v, 4) for k, v in last.items()},
        )
        return last
