"""Feature cache: encode each training image once (per config) and reuse its features across epochs.

When nothing before the encoder is trainable (Dinomaly; PiCo with the identity Stage I) and the
datamodule is deterministic per image path (no random augmentation), the frozen encoder's
output for an image never changes, so recomputing it every epoch is wasted work — the encoder is
most of a Dinomaly training step on CPU. ``FeatureCache(backbone)(images, keys)`` looks each
``keys[i]`` (the batch's ``path``) up and runs the encoder only on the images it has not seen.

Storage: ``"memory"`` (a dict of CPU tensors), ``"file"`` (one run-local file of fixed-size slots, read back
with ``pread``: the features live in the OS page cache, not in the process — ~0.9 GB less resident memory on
PiCo-Sim small — and the file is unlinked as soon as it is created, so nothing is left behind, even by a
killed run) or ``"disk"`` (one ``torch.save`` file per image under ``directory``, reusable by later runs with
the same key). ``"file"`` is not a memory map on purpose: the pages of a mapped file count in the process's
resident set while they are mapped, so a map would not lower the peak RSS a user sees. Features are stored in float16 by
default (``dtype="auto"``): 10-bit mantissa, relative rounding <= 2**-11 ~ 5e-4, finer than
bfloat16's 2**-8, which matters because even a bf16 backbone returns float32 residual-stream
values that validation/test (uncached) see unrounded; an image whose features exceed float16's
range (65504) is stored in float32. The cached value is returned from the first epoch on, so
every epoch sees identical features. ViT-S, 8 layers at 224 px: 8 x 256 x 384 x 2 bytes = 1.5 MiB
per image.

Safety: the namespace hashes ``key`` (give it the config hash of everything before the encoder,
see :func:`cache_key`) with the backbone's name, layers and precision; each entry also stores a
fingerprint of its image (per-channel mean and std) and a hit whose image differs raises — a
datamodule that is not deterministic per path, or two splits sharing paths, is caught instead
of silently training on wrong features. Images that require grad (a trainable stage before the
encoder) are refused: cached features would cut that stage's gradients.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from pico_lab.backbones.weights import atomic_torch_save, default_cache_dir
from pico_lab.memory import return_freed_memory

log = logging.getLogger(__name__)

STORAGES: tuple[str, ...] = ("memory", "file", "disk")
DTYPES: dict[str, torch.dtype | None] = {
    "auto": None,
    "float16": torch.float16,
    "bfloat16": torch.bfloat16,
    "float32": torch.float32,
}
FLOAT16_MAX = 65504.0


def cache_key(*parts: Any) -> str:
    """A short, stable hash of JSON-serialisable config parts (e.g. the resolved data and Stage I configs)."""
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def image_fingerprint(images: Tensor) -> Tensor:
    """(B, 6): per-channel mean and std of each image, float64 on CPU."""
    flat = images.detach().double().flatten(2)
    return torch.cat([flat.mean(-1), flat.std(-1)], dim=1).cpu()


class SlotFile:
    """Append-only store of equal-layout tensor lists in one anonymous (already unlinked) file.

    The first ``put`` fixes the layout (shapes and dtype of each tensor); every entry is one slot of
    that many bytes, written with ``pwrite`` and read with ``preadv`` into a fresh buffer.
    """

    def __init__(self, directory: Path) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        self._file = tempfile.TemporaryFile(dir=directory, prefix="pico-lab-features-")
        self._fd = self._file.fileno()
        self.layout: list[tuple[tuple[int, ...], torch.dtype]] | None = None
        self._sizes: list[int] = []  # bytes of each tensor of a slot
        self.slot_bytes = 0
        self.slots: dict[str, int] = {}

    def fits(self, tensors: list[Tensor]) -> bool:
        return self.layout is None or self.layout == [(tuple(t.shape), t.dtype) for t in tensors]

    def put(self, item: str, tensors: list[Tensor]) -> None:
        if self.layout is None:
            self.layout = [(tuple(t.shape), t.dtype) for t in tensors]
            self._sizes = [t.numel() * t.element_size() for t in tensors]
            self.slot_bytes = sum(self._sizes)
        elif not self.fits(tensors):
            raise ValueError(f"SlotFile: {item!r} has another layout than the file's {self.layout}")
        slot = self.slots.get(item, len(self.slots))
        data = b"".join(t.contiguous().view(torch.uint8).numpy().tobytes() for t in tensors)
        written = os.pwrite(self._fd, data, slot * self.slot_bytes)
        if written != len(data):
            raise OSError(f"feature cache file: wrote {written} of {len(data)} bytes (disk full?)")
        self.slots[item] = slot

    def get(self, item: str) -> list[Tensor] | None:
        slot = self.slots.get(item)
        if slot is None:
            return None
        buffer = bytearray(self.slot_bytes)
        if os.preadv(self._fd, [buffer], slot * self.slot_bytes) != self.slot_bytes:
            raise OSError(f"feature cache file: short read of slot {slot} ({item!r})")
        flat = torch.frombuffer(buffer, dtype=torch.uint8)
        tensors, start = [], 0
        for (shape, dtype), size in zip(self.layout, self._sizes):
            tensors.append(flat[start : start + size].view(dtype).reshape(shape))
            start += size
        return tensors

    def close(self) -> None:
        self._file.close()
        self.slots.clear()


class FeatureCache:
    """Callable ``cache(images, keys) -> list[Tensor]`` around a frozen backbone (not an ``nn.Module``:
    the owner registers the backbone itself, so state dicts hold it once).

    ``keys=None`` or ``enabled=False`` calls the backbone directly. Counters: ``encoded`` (images
    run through the encoder), ``hits``, ``misses``.
    """

    def __init__(
        self,
        backbone: torch.nn.Module,
        enabled: bool = True,
        storage: str = "memory",
        directory: str | None = None,
        key: str = "",
        dtype: str = "auto",
        verify: bool = True,
        max_memory_gb: float | None = None,
        fingerprint_atol: float = 1e-4,
        cache_dir: str | None = None,
    ) -> None:
        if storage not in STORAGES:
            raise ValueError(f"FeatureCache: storage={storage!r}; expected one of {list(STORAGES)}")
        if dtype not in DTYPES:
            raise ValueError(f"FeatureCache: dtype={dtype!r}; expected one of {list(DTYPES)}")
        self.backbone = backbone
        self.enabled = bool(enabled)
        self.storage = storage
        self.verify = verify
        self.fingerprint_atol = fingerprint_atol
        self.max_memory_bytes = None if max_memory_gb is None else int(max_memory_gb * 2**30)
        chosen = DTYPES[dtype] or torch.float16
        self.dtype: torch.dtype = chosen
        identity = [getattr(backbone, "name", type(backbone).__name__), getattr(backbone, "layers", None)]
        identity += [getattr(backbone, "precision", None), key, str(chosen)]
        label = re.sub(r"[^A-Za-z0-9._-]+", "_", str(identity[0]))
        self.namespace = f"{label}-{cache_key(*identity)}"
        self.directory: Path | None = None
        self._slots: SlotFile | None = None
        self._fingerprints: dict[str, Tensor] = {}  # of the "file" storage's entries (48 bytes each)
        if storage in ("disk", "file"):
            self.directory = Path(directory).expanduser() if directory else default_cache_dir(cache_dir) / "features"
            self.directory = self.directory / self.namespace if storage == "disk" else self.directory
        self._memory: dict[str, tuple[list[Tensor], Tensor]] = {}
        self._memory_bytes = 0
        self._memory_full_warned = False
        self.encoded = 0
        self.hits = 0
        self.misses = 0

    # Storage -----------------------------------------------------------------------------------
    def _file(self, item: str) -> Path:
        digest = hashlib.sha1(item.encode()).hexdigest()
        return self.directory / digest[:2] / f"{digest}.pt"

    def _get(self, item: str) -> tuple[list[Tensor], Tensor] | None:
        if self.storage == "memory" or item in self._memory:
            return self._memory.get(item)
        if self.storage == "file":
            features = self._slots.get(item) if self._slots is not None else None
            return None if features is None else (features, self._fingerprints[item])
        file = self._file(item)
        if not file.is_file():
            return None
        try:
            entry = torch.load(file, map_location="cpu", weights_only=True)
        except Exception as err:  # a truncated file from a killed run: recompute it
            log.warning("feature cache entry %s unreadable (%s); recomputing", file, err)
            return None
        if entry.get("item") != item:
            raise RuntimeError(f"feature cache file {file} holds {entry.get('item')!r}, expected {item!r} (hash clash)")
        return entry["features"], entry["fingerprint"]

    def _put(self, item: str, features: list[Tensor], fingerprint: Tensor) -> None:
        if self.storage == "disk":
            payload = {"item": item, "features": features, "fingerprint": fingerprint}
            atomic_torch_save(payload, self._file(item))
            return
        if self.storage == "file":
            if self._slots is None:
                self._slots = SlotFile(self.directory)
            if self._slots.fits(features):  # else (float32 fallback of an image beyond float16): kept in memory
                self._slots.put(item, features)
                self._fingerprints[item] = fingerprint
                return
        size = sum(f.numel() * f.element_size() for f in features)
        if self.max_memory_bytes is not None and self._memory_bytes + size > self.max_memory_bytes:
            if not self._memory_full_warned:
                log.warning("feature cache reached max_memory_gb; further images are encoded every epoch")
                self._memory_full_warned = True
            return
        self._memory[item] = (features, fingerprint)
        self._memory_bytes += size

    def _store_form(self, features: list[Tensor]) -> list[Tensor]:
        dtype = self.dtype
        if dtype == torch.float16 and any(f.abs().max() > FLOAT16_MAX for f in features):
            dtype = torch.float32
        return [f.detach().to("cpu", dtype).contiguous().clone() for f in features]

    # Call --------------------------------------------------------------------------------------
    def __call__(self, images: Tensor, keys: Sequence[str] | None = None) -> list[Tensor]:
        if not self.enabled or keys is None or images.shape[0] == 0:
            self.encoded += images.shape[0]
            return self.backbone(images)
        keys = list(keys)
        if len(keys) != images.shape[0]:
            raise ValueError(f"FeatureCache: {len(keys)} keys for a batch of {images.shape[0]} images")
        if images.requires_grad and torch.is_grad_enabled():
            raise RuntimeError(
                "FeatureCache got images that require grad (a trainable stage before the encoder): cached "
                "features would cut its gradients; disable the feature cache for this model"
            )
        size = "x".join(str(s) for s in images.shape[1:])
        items = [f"{k}|{size}" for k in keys]
        fingerprints = image_fingerprint(images)
        entries = [self._get(item) for item in items]
        missing = [i for i, e in enumerate(entries) if e is None]
        self.hits += len(items) - len(missing)
        self.misses += len(missing)
        if self.verify:
            for item, entry, fp in zip(items, entries, fingerprints):
                if entry is not None and not torch.allclose(entry[1], fp, atol=self.fingerprint_atol, rtol=0):
                    raise RuntimeError(
                        f"FeatureCache: image {item!r} differs from the one cached under that key — the datamodule "
                        "is not deterministic per path (random augmentation?) or two splits share paths; "
                        "disable the cache or make paths unique"
                    )
        if missing:
            computed = self.backbone(images[missing])
            self.encoded += len(missing)
            for j, i in enumerate(missing):
                stored = self._store_form([f[j] for f in computed])
                self._put(items[i], stored, fingerprints[i])
                entries[i] = (stored, fingerprints[i])
        return [
            torch.stack([entry[0][layer].float() for entry in entries]).to(images.device)  # float32 first: a float16
            # stack inside a bf16 autocast region (Trainer precision bf16-mixed) is an autocast error
            for layer in range(len(entries[0][0]))
        ]

    def stats(self) -> dict[str, int | str]:
        return {
            "encoded": self.encoded,
            "hits": self.hits,
            "misses": self.misses,
            "memory_items": len(self._memory),
            "file_items": 0 if self._slots is None else len(self._slots.slots),
            "memory_bytes": self._memory_bytes,
            "storage": self.storage,
        }

    def clear(self) -> None:
        """Forget the in-memory entries and hand their pages back to the OS; the "file" storage's file is
        closed (it was never linked in a directory, so it is gone); "disk" files stay: delete ``directory``
        to drop them."""
        if self._slots is not None:
            self._slots.close()
            self._slots = None
        self._fingerprints.clear()
        self._memory.clear()
        self._memory_bytes = 0
        return_freed_memory()
