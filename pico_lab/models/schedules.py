"""Learning-rate schedules as LambdaLR factories (Hydra partials: ``scheduler(optimizer)``).

Every step-counted point of a schedule (warm-up, decay start) is a *fraction* of ``total_steps``, so the
same config means the same shape at any budget: an official schedule keeps the fraction it is of the
official run (Dinomaly: 100 warm-up iterations of 10,000 = 0.01). ``total_steps=None`` is filled in by
the LightningModule (:meth:`pico_lab.models.module.AnomalyModule.schedule_steps`).
"""

from __future__ import annotations

import math

import torch


def fraction_to_steps(fraction: float, total_steps: int) -> int:
    """``round(fraction x total_steps)``; 0 only for a zero fraction (a positive one is at least 1 step)."""
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"a schedule fraction must be in [0, 1], got {fraction}")
    steps = int(round(fraction * total_steps))
    return max(steps, 1) if fraction > 0 else 0


def _check_total(name: str, total_steps: int | None) -> int:
    if total_steps is None or total_steps <= 0:
        raise ValueError(f"{name} needs total_steps > 0, got {total_steps}")
    return int(total_steps)


def warm_cosine(
    optimizer: torch.optim.Optimizer,
    total_steps: int | None = None,
    warmup_fraction: float = 0.0,
    final_ratio: float = 0.1,
) -> torch.optim.lr_scheduler.LambdaLR:
    """Linear warm-up over ``warmup_fraction`` of the run, then cosine decay to ``final_ratio`` x lr at its end.

    Dinomaly's WarmCosineScheduler (2e-3 -> 2e-4, 100 warm-up of 10,000 iterations) is
    ``warmup_fraction=0.01, final_ratio=0.1``.
    """
    total = _check_total("warm_cosine", total_steps)
    warmup = fraction_to_steps(warmup_fraction, total)

    def factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        progress = min(1.0, (step - warmup) / max(1, total - warmup))
        return final_ratio + (1 - final_ratio) * 0.5 * (1 + math.cos(math.pi * progress))

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)


def warmup_stable_decay(
    optimizer: torch.optim.Optimizer,
    total_steps: int | None = None,
    warmup_fraction: float = 0.01,
    decay_fraction: float = 0.1,
    final_ratio: float = 0.1,
    stop_step: int | None = None,
) -> torch.optim.lr_scheduler.LambdaLR:
    """WSD: linear warm-up, constant lr, then a linear decay to ``final_ratio`` x lr over the last steps.

    Warm-up is ``warmup_fraction`` of ``total_steps`` (the *horizon*); the decay covers the last
    ``decay_fraction`` of ``stop_step`` (where this run stops; ``None`` = the horizon). Before its decay the
    value at a step does not depend on where the run stops, so the stable-phase checkpoints of one long
    run can each be decayed into a valid shorter run (Hägele et al. 2024, "Scaling laws and compute-optimal
    training beyond fixed training durations"; ``task=learning_curve``).
    """
    total = _check_total("warmup_stable_decay", total_steps)
    stop = _check_total("warmup_stable_decay (stop_step)", stop_step if stop_step is not None else total)
    warmup = fraction_to_steps(warmup_fraction, total)
    decay = fraction_to_steps(decay_fraction, stop)
    decay_start = stop - decay

    def factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        if decay and step >= decay_start:
            progress = min(1.0, (step - decay_start + 1) / decay)
            return 1.0 - (1.0 - final_ratio) * progress
        return 1.0

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
