"""The model interface every ``model`` plugin implements (anomalib's torch-model side).

A model is a pure ``nn.Module``: no Lightning, no optimiser. It maps a batch (named fields,
:mod:`pico_lab.data.batch`) to outputs and holds a dict of named, weighted loss plugins.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor, nn

from pico_lab.data.batch_pairs import with_partners


class WeightedLoss(nn.Module):
    """Base class of ``loss`` plugins: ``forward(outputs, batch, step) -> scalar`` times ``weight``.

    ``schedule_steps`` is the step count that the fractions of a loss's own schedule refer to (Dinomaly's
    hard-mining ramp); the LightningModule sets it before training (:meth:`AnomalyModel.set_schedule_steps`).
    """

    def __init__(self, weight: float = 1.0) -> None:
        super().__init__()
        self.weight = float(weight)
        self.schedule_steps: int | None = None

    def forward(self, outputs: dict[str, Tensor], batch: dict, step: int) -> Tensor:  # pragma: no cover
        raise NotImplementedError


class AnomalyModel(nn.Module):
    """Interface: ``forward`` (training outputs), ``predict`` (maps/scores), ``compute_losses``.

    ``predict`` returns ``anomaly_map`` (B, 1, H, W) at the input resolution, ``pred_score`` (B,)
    and ``uncertainty`` (B,), the global reconstruction error used by active policies.

    A ``training_free`` model (PatchCore) has no optimiser: instead of training steps the
    LightningModule calls its ``fit(batches)`` once with one ordered pass over the training split.
    """

    training_free: bool = False

    def __init__(self, losses: Mapping[str, WeightedLoss] | None = None) -> None:
        super().__init__()
        # A loss set to null in the config (e.g. ``model.losses.dir=null``) is switched off.
        self.losses = nn.ModuleDict({k: v for k, v in (losses or {}).items() if v is not None})

    def forward(self, batch: dict) -> dict[str, Tensor]:  # pragma: no cover
        raise NotImplementedError

    def predict(self, batch: dict) -> dict[str, Tensor]:  # pragma: no cover
        raise NotImplementedError

    def fit(self, batches) -> None:  # pragma: no cover - training-free models only
        raise NotImplementedError(f"{type(self).__name__} is trained by optimisation, not by fit()")

    @property
    def fitted(self) -> bool:
        return True

    def prepare(self, train_batches) -> None:
        """Called once before fitting with the training loader (e.g. to pre-train a stage)."""

    def set_schedule_steps(self, steps: int) -> None:
        """The run's schedule length, for losses whose schedules are fractions of it."""
        for loss in self.losses.values():
            loss.schedule_steps = int(steps)

    def compute_losses(self, batch: dict, step: int) -> dict[str, Tensor]:
        """Named, weighted loss terms; the LightningModule optimises their sum.

        The partners of a paired batch (``data.pairs``) are appended as extra samples for every model, so
        each optimiser step sees the loader's whole batch (``data.batch_size`` images, partners included).
        """
        if not self.losses:
            raise ValueError(f"{type(self).__name__} has no losses configured; set model.losses in the config")
        batch = with_partners(batch)
        outputs = self(batch)
        return {name: loss.weight * loss(outputs, batch, step) for name, loss in self.losses.items()}

    def validation_losses(self, batch: dict, step: int) -> dict[str, Tensor]:
        """The training objective on a validation batch (eval mode); ``{}`` where it is not defined there."""
        return self.compute_losses(batch, step)

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]


def top_k_mean(maps: Tensor, fraction: float) -> Tensor:
    """Mean of the top ``fraction`` of pixels per map (Dinomaly's score uses 1 %)."""
    flat = maps.flatten(1)
    k = max(1, int(flat.shape[1] * fraction + 0.5))
    return flat.topk(k, dim=1).values.mean(dim=1)


def check_finite(name: str, value: Tensor) -> Tensor:
    if not torch.isfinite(value).all():
        raise FloatingPointError(f"{name} is not finite")
    return value
