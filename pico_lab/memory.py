"""Handing memory back between the phases of a run (training -> testing), so a phase's peak does not
stack on what the previous one no longer needs."""

from __future__ import annotations

import ctypes
import gc
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the cache imports this module; it needs no Lightning
    import lightning as L


def return_freed_memory() -> None:
    """Collect garbage, then ask glibc to return its free arena pages to the OS (else RSS stays put)."""
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc
        pass


def release_training_state(trainer: L.Trainer, module: L.LightningModule) -> None:
    """Drop the optimiser's moments and the last gradients once the final checkpoint is written
    (AdamW holds two copies of every trainable parameter); testing needs neither."""
    for optimizer in trainer.optimizers:
        optimizer.state.clear()
    module.zero_grad(set_to_none=True)
    return_freed_memory()
