"""The generic LightningModule around any ``AnomalyModel`` (anomalib's lightning-model side).

It owns only optimisation and loop plumbing: the optimiser and scheduler are Hydra partials,
losses come from the model, evaluation lives in the evaluator callback. Hyper-parameters are
stored as plain Python containers so checkpoints load with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import inspect
import random
from collections.abc import Callable
from typing import Any

import lightning as L
import numpy as np
import torch
from torch import Tensor

from pico_lab.data.batch import STRING_FIELDS
from pico_lab.models.base import AnomalyModel


def rng_states() -> dict:
    """Global torch / numpy / python RNG states as plain containers (loadable with weights_only)."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    version, state, gauss = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {
            "kind": kind,
            "keys": keys.tolist(),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached": float(cached),
        },
        "python": {"version": version, "state": list(state), "gauss": gauss},
    }


def set_rng_states(states: dict) -> None:
    torch.set_rng_state(states["torch"])
    n = states["numpy"]
    np.random.set_state((n["kind"], np.asarray(n["keys"], dtype=np.uint32), n["pos"], n["has_gauss"], n["cached"]))
    p = states["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss"]))


class AnomalyModule(L.LightningModule):
    """Train on the sum of the model's named losses; predict maps, scores and uncertainty.

    ``threshold_quantile``: the image threshold is this quantile of the validation (normal-only)
    scores, fixed at the end of each validation epoch and saved with the checkpoint — never
    fitted on test data.

    ``schedule_steps``: the step count that every schedule's fractions refer to (lr warm-up and decay
    points, the hard-mining ramp); ``None`` = this run's step budget. ``task=learning_curve`` fixes it to the
    curve's longest run so that every point shares one warm-up and ramp; a scheduler that takes
    ``stop_step`` (WSD) still decays at the end of *this* run.
    """

    def __init__(
        self,
        model: AnomalyModel,
        optimizer: Callable[..., torch.optim.Optimizer],
        scheduler: Callable[..., Any] | None = None,
        config: dict | None = None,
        threshold_quantile: float = 0.99,
        gradient_clip_norm: float | None = None,
        schedule_steps: int | None = None,
    ) -> None:
        super().__init__()
        self.model = model
        self.optimizer_factory = optimizer
        self.scheduler_factory = scheduler
        self.threshold_quantile = threshold_quantile
        self.gradient_clip_norm = gradient_clip_norm
        self.schedule_steps = schedule_steps
        # Plain containers only: the resolved run config, never live objects.
        self.save_hyperparameters({"config": config or {}, "threshold_quantile": threshold_quantile})
        self.register_buffer("image_threshold", torch.tensor(float("nan")))
        self._val_scores: list[Tensor] = []
        self._pending_rng: dict | None = None

    def forward(self, batch: dict) -> dict[str, Tensor]:
        return self.model.predict(batch)

    # -- exact resumption: RNG states travel with the checkpoint ----------------------------------
    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["rng_states"] = rng_states()

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        # Applied at the first training batch after the restore, once the resumed data loader has
        # been created (creating it draws from the global RNG), so that batch sees the saved state.
        self._pending_rng = checkpoint.get("rng_states")

    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        if getattr(self, "_pending_rng", None):
            set_rng_states(self._pending_rng)
            self._pending_rng = None

    def on_fit_start(self) -> None:
        datamodule = getattr(self.trainer, "datamodule", None)
        if self.model.training_free:
            # Fit once from one ordered pass over the training split (no partners), then stop: the
            # fit loop runs no training step, validation and testing go on as for any model.
            if not self.model.fitted:
                if self.trainer.world_size > 1:  # each rank would see only its shard of the training split
                    raise ValueError(
                        f"{type(self.model).__name__} is fitted in one process; run it on one device "
                        f"(trainer.devices=1), not {self.trainer.world_size}"
                    )
                if datamodule is None:
                    raise ValueError(f"{type(self.model).__name__} is fitted from a datamodule's training split")
                loader = getattr(datamodule, "fit_dataloader", datamodule.train_dataloader)()
                self.model.fit(loader)
            self.trainer.should_stop = True
        elif datamodule is not None:
            self.model.prepare(datamodule.train_dataloader())

    def on_fit_end(self) -> None:
        """Testing never reads cached training features: free them before the test set is run."""
        release = getattr(self.model, "release_feature_cache", None)
        if release is not None:
            release()

    def training_step(self, batch: dict, batch_idx: int) -> Tensor:
        terms = self.model.compute_losses(batch, step=self.global_step)
        for name, value in terms.items():
            if not torch.isfinite(value):
                raise FloatingPointError(
                    f"loss {name!r} is {value.item()} at step {self.global_step} (epoch {self.current_epoch}); "
                    "training stopped before writing a NaN checkpoint"
                )
            self.log(f"train/{name}", value.detach(), batch_size=len(batch["image"]))
        total = torch.stack(list(terms.values())).sum()
        self.log("train/loss", total.detach(), prog_bar=True, batch_size=len(batch["image"]))
        return total

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        outputs = self.model.predict(batch)
        self._val_scores.append(outputs["pred_score"].detach().float().cpu())
        self.log("val/score", outputs["pred_score"].float().mean(), batch_size=len(batch["image"]))
        if self.model.losses and not self.model.training_free:
            # The training objective on held-out normal objects (eval mode, partners included when the
            # validation loader pairs): the only signal schedules and learning rates are chosen on.
            terms = self.model.validation_losses(batch, step=self.global_step)
            if terms:
                total = torch.stack([t.detach().float() for t in terms.values()]).sum()
                self.log("val/loss", total, batch_size=len(batch["image"]), sync_dist=self.trainer.world_size > 1)

    def on_validation_epoch_end(self) -> None:
        if self._val_scores:
            scores = torch.cat(self._val_scores)
            scores = self.all_gather(scores).flatten() if self.trainer.world_size > 1 else scores
            self.image_threshold.fill_(torch.quantile(scores.float(), self.threshold_quantile).item())
        self._val_scores.clear()

    def test_step(self, batch: dict, batch_idx: int) -> dict:
        outputs = {k: v.detach().float() for k, v in self.model.predict(batch).items()}
        outputs.update({k: batch[k] for k in ("label", "object_label", "mask") if k in batch})
        outputs.update({k: batch[k] for k in STRING_FIELDS if k in batch})
        return outputs

    def predict_step(self, batch: dict, batch_idx: int) -> dict:
        return self.test_step(batch, batch_idx)

    def configure_gradient_clipping(self, optimizer, gradient_clip_val=None, gradient_clip_algorithm=None) -> None:
        """Clip by global norm when the protocol asks for it (Dinomaly: 0.1); trainer clipping also applies."""
        if self.gradient_clip_norm:
            torch.nn.utils.clip_grad_norm_(self.model.trainable_parameters(), self.gradient_clip_norm)
        self.clip_gradients(optimizer, gradient_clip_val, gradient_clip_algorithm)

    def _step_budget(self) -> int:
        """The run's optimiser steps: ``max_steps``, else epochs x batches (limits applied).

        Not ``trainer.estimated_stepping_batches``: that builds the train loader before a resumed
        run restores the loader's saved position, and Lightning then never applies it.
        """
        trainer = self.trainer
        if trainer.max_steps and trainer.max_steps > 0:
            return int(trainer.max_steps)
        batches = len(trainer.datamodule.train_dataloader())
        limit = trainer.limit_train_batches
        if isinstance(limit, int):
            batches = min(batches, limit)
        elif limit is not None:
            batches = int(batches * limit)
        return max(1, batches * max(1, trainer.max_epochs or 1) // max(1, trainer.accumulate_grad_batches))

    def configure_optimizers(self) -> Any:
        if self.model.training_free:
            return None  # nothing to optimise (Lightning runs the fit loop without an optimiser)
        budget = self._step_budget()
        horizon = int(self.schedule_steps or budget)
        self.model.set_schedule_steps(horizon)
        optimizer = self.optimizer_factory(self.model.trainable_parameters())
        if self.scheduler_factory is None:
            return optimizer
        keywords = getattr(self.scheduler_factory, "keywords", {})
        accepts = inspect.signature(getattr(self.scheduler_factory, "func", self.scheduler_factory)).parameters
        filled = {}
        if "total_steps" in keywords and keywords["total_steps"] is None:
            filled["total_steps"] = horizon
        if "stop_step" in accepts and keywords.get("stop_step") is None:  # WSD decays where this run stops
            filled["stop_step"] = budget
        scheduler = self.scheduler_factory(optimizer, **filled)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
