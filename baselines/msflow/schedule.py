"""MSFlow's learning-rate schedule as one LambdaLR (official ``train.py``, ``default.py``).

The official run is 25 meta-epochs x 4 sub-epochs = 100 scheduler steps: a linear warm-up from 0.1 x lr
over the first 3 meta-epochs (12 % of training), then x 0.33 at sub-epochs 70 and 90 (70 % and 90 %).
Here the same shape is applied per optimisation step over the run's step budget.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from pico_lab.models.schedules import fraction_to_steps


def warmup_multistep(
    optimizer: torch.optim.Optimizer,
    total_steps: int | None = None,
    warmup_fraction: float = 0.12,
    warmup_from: float = 0.1,
    milestones: Sequence[float] = (0.7, 0.9),
    gamma: float = 0.33,
) -> torch.optim.lr_scheduler.LambdaLR:
    """Linear warm-up ``warmup_from`` -> 1 over ``warmup_fraction`` of the run, then x ``gamma`` at each milestone.

    ``total_steps=None`` is filled in by the LightningModule with the trainer's step budget.
    """
    if total_steps is None or total_steps <= 0:
        raise ValueError(f"warmup_multistep needs total_steps > 0, got {total_steps}")
    warmup = fraction_to_steps(warmup_fraction, total_steps)
    marks = sorted(fraction_to_steps(m, total_steps) for m in milestones)

    def factor(step: int) -> float:
        value = 1.0
        if step < warmup:
            value = warmup_from + (1.0 - warmup_from) * step / warmup
        return value * gamma ** sum(step >= m for m in marks)

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
