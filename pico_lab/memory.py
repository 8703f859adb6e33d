"""Handing memory back to the OS: large freed tensors at once (glibc's mmap threshold pinned, where asked), and
between the phases of a run (training -> testing), so a phase's peak does not stack on what the previous one no
longer needs."""

from __future__ import annotations

import ctypes
import gc
import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the cache imports this module; it needs no Lightning
    import lightning as L


#: glibc's ``mallopt`` parameter number of the mmap threshold (``malloc.h``).
M_MMAP_THRESHOLD = -3
#: The pinned threshold: every allocation of 1 MiB or more is its own mapping, returned to the OS when freed.
MMAP_THRESHOLD_BYTES = 1 << 20


def pin_mmap_threshold(size: int = MMAP_THRESHOLD_BYTES) -> bool:
    """Fix glibc's mmap threshold at ``size`` bytes; whether it took effect (False off glibc, or where the user set
    ``MALLOC_MMAP_THRESHOLD_``, which glibc applied at start-up and which wins).

    glibc raises the threshold dynamically to the largest mapping freed so far (up to 32 MiB), after which
    activation-sized tensors (6–24 MiB in a PiCo training step) come from the heap, whose freed holes stay
    resident: 8 cached training steps of the main job's PiCo (fp32) peaked at ≈ 3.0 GiB dynamic and ≈ 2.15 GiB
    pinned, but each step took ≈ 20 % longer pinned on a steady host (the fresh mappings' page faults;
    ``outputs/reference/profiles/mmap_threshold_ab.txt``), so runs do not pin by default; the PatchCore bench suite
    does, because anomalib's coreset loop grew the heap past 24 GiB the same way.
    """
    if os.environ.get("MALLOC_MMAP_THRESHOLD_"):
        return False
    try:
        return bool(ctypes.CDLL("libc.so.6").mallopt(M_MMAP_THRESHOLD, int(size)))
    except (OSError, AttributeError):  # not glibc
        return False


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
