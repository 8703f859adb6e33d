"""Memory a run holds: the allocator it runs on (tcmalloc where installed), glibc's mmap threshold pinned where asked,
and memory handed back between the phases of a run (training -> testing), so a phase's peak does not stack on what
the previous one no longer needs."""

from __future__ import annotations

import ctypes
import gc
import os
import sys
from ctypes.util import find_library
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the cache imports this module; it needs no Lightning
    import lightning as L


#: ``PICO_LAB_ALLOCATOR`` values: run under tcmalloc where it is installed (the default), or the C library's malloc.
ALLOCATORS = ("tcmalloc", "system")
#: tcmalloc's shared library (Debian / Ubuntu: ``apt-get install libtcmalloc-minimal4``), found by the dynamic loader.
TCMALLOC_LIBRARY = "libtcmalloc_minimal.so.4"


def allocator() -> str:
    """The malloc this process runs on: ``tcmalloc`` or ``jemalloc`` (preloaded), else ``glibc`` on Linux,
    ``system`` elsewhere."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return "system"
    found = [name for name in ("tcmalloc", "jemalloc") if f"lib{name}" in maps]
    return found[0] if found else "glibc"


def tcmalloc_environment() -> dict[str, str]:
    """The variables that start a process under tcmalloc (``LD_PRELOAD`` and, unless the user set it, tcmalloc's
    report of single allocations over 1 GiB switched off: PatchCore's feature banks); empty off Linux, where the
    library is not installed, where ``LD_PRELOAD`` already names an allocator (the user's choice, or this process
    after its exec), or with ``PICO_LAB_ALLOCATOR=system``. An unknown value is a one-line error."""
    choice = os.environ.get("PICO_LAB_ALLOCATOR", "tcmalloc")
    if choice not in ALLOCATORS:
        sys.exit(f"error: PICO_LAB_ALLOCATOR={choice!r}: expected one of {', '.join(ALLOCATORS)}")
    preload = os.environ.get("LD_PRELOAD", "")
    if choice != "tcmalloc" or not sys.platform.startswith("linux") or "malloc" in preload:
        return {}
    if find_library("tcmalloc_minimal") != TCMALLOC_LIBRARY:  # the loader's cache (ldconfig), nothing loaded here
        return {}
    threshold = os.environ.get("TCMALLOC_LARGE_ALLOC_REPORT_THRESHOLD", str(1 << 40))
    return {"LD_PRELOAD": f"{TCMALLOC_LIBRARY} {preload}".strip(), "TCMALLOC_LARGE_ALLOC_REPORT_THRESHOLD": threshold}


def exec_under_tcmalloc() -> None:
    """Start this command again under tcmalloc (``LD_PRELOAD``), once, before anything is allocated in earnest.

    glibc's heap keeps the holes that freed activations leave: the main job's PiCo at fp32 grew from 2.7 to 3.2 GiB
    over its first 150 training steps; under tcmalloc the same steps held 2.3 GiB, flat after step 25, at the same
    step time (``outputs/reference/profiles/allocator_ab.txt``). Pinning glibc's mmap threshold also keeps the RSS
    down but costs ~20 % a step in page faults (:func:`pin_mmap_threshold`). Nothing is done where
    :func:`tcmalloc_environment` is empty.
    """
    environment = tcmalloc_environment()
    if not environment:
        return
    preload = os.environ.get("LD_PRELOAD", "")
    os.environ.update(environment)
    try:
        os.execv(sys.executable, sys.orig_argv)
    except OSError:  # the command goes on under glibc
        os.environ["LD_PRELOAD"] = preload


#: glibc's ``mallopt`` parameter number of the mmap threshold (``malloc.h``).
M_MMAP_THRESHOLD = -3
#: The pinned threshold: every allocation of 1 MiB or more is its own mapping, returned to the OS when freed.
MMAP_THRESHOLD_BYTES = 1 << 20


def pin_mmap_threshold(size: int = MMAP_THRESHOLD_BYTES) -> bool:
    """Fix glibc's mmap threshold at ``size`` bytes; whether it took effect (False off glibc, or where the user set
    ``MALLOC_MMAP_THRESHOLD_``, which glibc applied at start-up and which wins, or under another allocator).

    glibc raises the threshold dynamically to the largest mapping freed so far (up to 32 MiB), after which
    activation-sized tensors (6–24 MiB in a PiCo training step) come from the heap, whose freed holes stay
    resident: 8 cached training steps of the main job's PiCo (fp32) peaked at ≈ 3.0 GiB dynamic and ≈ 2.15 GiB
    pinned, but each step took ≈ 20 % longer pinned on a steady host (the fresh mappings' page faults;
    ``outputs/reference/profiles/mmap_threshold_ab.txt``), so runs do not pin by default; the PatchCore bench suite
    does, because anomalib's coreset loop grew the heap past 24 GiB the same way.
    """
    if os.environ.get("MALLOC_MMAP_THRESHOLD_") or allocator() != "glibc":
        return False
    try:
        return bool(ctypes.CDLL("libc.so.6").mallopt(M_MMAP_THRESHOLD, int(size)))
    except (OSError, AttributeError):  # not glibc
        return False


def return_freed_memory() -> None:
    """Collect garbage, then ask the allocator to return its free pages to the OS (else RSS stays put): glibc's
    ``malloc_trim``, tcmalloc's ``MallocExtension_ReleaseFreeMemory``."""
    gc.collect()
    try:
        if allocator() == "tcmalloc":
            ctypes.CDLL(None).MallocExtension_ReleaseFreeMemory()
        else:
            ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # neither
        pass


def release_training_state(trainer: L.Trainer, module: L.LightningModule) -> None:
    """Drop the optimiser's moments and the last gradients once the final checkpoint is written
    (AdamW holds two copies of every trainable parameter); testing needs neither."""
    for optimizer in trainer.optimizers:
        optimizer.state.clear()
    module.zero_grad(set_to_none=True)
    return_freed_memory()
