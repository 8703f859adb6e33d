"""Feature cache: encode each training image once (per config) and reuse its features across epochs.

When nothing before the encoder is trainable (Dinomaly; PiCo with the identity Stage I) and the
datamodule is deterministic per image path (no random augmentation), the frozen encoder's
output for an image never changes, so recomputing it every epoch is wasted work — the encoder is
most of a Dinomaly training step on CPU. ``FeatureCache(backbone)(images, keys)`` looks each
``keys[i]`` (the batch's ``path``) up and runs the encoder only on the images it has not seen.

Storage: ``"memory"`` (a dict of CPU tensors) or ``"disk"`` (one ``torch.save`` file per image under
``directory``, reusable by later runs with the same key). Features are stored in float16 by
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

import ctypes
import gc
import hashlib
import json
import logging
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from pico_lab.backbones.weights import atomic_torch_save, default_cache_dir

log = logging.getLogger(__name__)

STORAGES: tuple[str, ...] = ("memory", "disk")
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
        if storage == "disk":
            self.directory = Path(directory).expanduser() if directory else default_cache_dir(cache_dir) / "features"
            self.directory = self.directory / self.namespace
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
        if self.storage == "memory":
            return self._memory.get(item)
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
            "memory_bytes": self._memory_bytes,
            "storage": self.storage,
        }

    def clear(self) -> None:
        """Forget the in-memory entries and hand their pages back to the OS (disk files stay: delete
        ``directory`` to drop them)."""
        self._memory.clear()
        self._memory_bytes = 0
        gc.collect()
        try:  # glibc keeps freed small blocks in its arenas; malloc_trim returns them (RSS drops)
            ctypes.CDLL("libc.so.6").malloc_trim(0)
        except (OSError, AttributeError):
            pass
