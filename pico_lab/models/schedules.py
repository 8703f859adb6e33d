"""Learning-rate schedules as LambdaLR factories (Hydra partials: ``scheduler(optimizer)``)."""

from __future__ import annotations

import math

import torch


def warm_cosine(
    optimizer: torch.optim.Optimizer,
    total_steps: int | None = None,
    warmup_steps: int = 0,
    final_ratio: float = 0.1,
) -> torch.optim.lr_scheduler.LambdaLR:
    """Linear warm-up to the base lr, then cosine decay to ``final_ratio`` x base lr at ``total_steps``.

    Dinomaly's WarmCosineScheduler (2e-3 -> 2e-4, 100 warm-up iterations) is ``final_ratio=0.1``.
    ``total_steps=None`` is filled in by the LightningModule with the trainer's step budget.
    """
    if total_steps is None or total_steps <= 0:
        raise ValueError(f"warm_cosine needs total_steps > 0, got {total_steps}")

    def factor(step: int) -> float:
        if step < warmup_steps:
            return (step + 1) / warmup_steps
        progress = min(1.0, (step - warmup_steps) / max(1, total_steps - warmup_steps))
        return final_ratio + (1 - final_ratio) * 0.5 * (1 + math.cos(math.pi * progress))

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
