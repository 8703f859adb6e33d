"""Pairs for invariance losses (DIR, Retinex): the same object seen under two conditions.

``illumination``: the same (object, view) under two different illuminations — spatially aligned,
so features can be compared token-wise. ``view``: the same object (and illumination) from two
different views — not aligned, compare pooled features. ``mixed``: either, chosen per sample.
Each item is the anchor's fields plus ``pair`` (the partner's fields) and ``pair_type``; the
default collate stacks the nested dict, so ``batch["pair"]["image"]`` is (B, 3, H, W).
"""

from __future__ import annotations

from collections import defaultdict

import torch
from torch.utils.data import Dataset

from pico_lab.data.errors import DataError
from pico_lab.data.records import ImageDataset

PAIR_MODES = ("illumination", "view", "mixed")


class PairedDataset(Dataset):
    """Wraps an :class:`ImageDataset`; item ``i`` is record ``i`` with a random partner."""

    def __init__(self, base: ImageDataset, mode: str) -> None:
        if mode not in PAIR_MODES:
            raise ValueError(f"pair mode must be one of {PAIR_MODES}, got {mode!r}")
        self.base = base
        self.mode = mode
        by_view: dict[tuple, list[int]] = defaultdict(list)
        by_light: dict[tuple, list[int]] = defaultdict(list)
        for i, r in enumerate(base.records):
            by_view[(r.category, r.object, r.view)].append(i)
            by_light[(r.category, r.object, r.illumination)].append(i)
        self._partners = {
            "illumination": [[j for j in by_view[(r.category, r.object, r.view)] if j != i]
                             for i, r in enumerate(base.records)],
            "view": [[j for j in by_light[(r.category, r.object, r.illumination)] if j != i]
                     for i, r in enumerate(base.records)],
        }
        kinds = ("illumination", "view") if mode == "mixed" else (mode,)
        lonely = [i for i in range(len(base.records)) if not any(self._partners[k][i] for k in kinds)]
        if lonely:
            example = base.records[lonely[0]]
            wanted = {"illumination": "two illuminations of each (object, view)",
                      "view": "two views of each (object, illumination)",
                      "mixed": "two illuminations or two views of each image's object"}[mode]
            raise DataError(
                f"pairs={mode}: {len(lonely)} image(s) have no partner, e.g. {example.path} "
                f"(object {example.category}/{example.object}); expected {wanted}"
            )

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, index: int) -> dict:
        # torch's generator: seeded per worker and per epoch by the DataLoader (and seed_everything)
        kinds = [k for k in (("illumination", "view") if self.mode == "mixed" else (self.mode,))
                 if self._partners[k][index]]
        kind = kinds[int(torch.randint(len(kinds), (1,)))]
        options = self._partners[kind][index]
        partner = options[int(torch.randint(len(options), (1,)))]
        item = self.base[index]
        item["pair"] = self.base[partner]
        item["pair_type"] = kind
        return item
