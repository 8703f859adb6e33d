"""Find condition pairs inside a batch from its named fields (no extra sampler state needed).

- illumination pairs: same (category, object, view), different illumination — pixel-aligned.
- pose pairs: same (category, object), different view — not aligned, compared after pooling.
The pair-aware sampler of the data module makes sure batches contain such pairs.
"""

from __future__ import annotations

import torch
from torch import Tensor

PAIR_FIELDS = (
    "image",
    "mask",
    "label",
    "object_label",
    "category",
    "object",
    "view",
    "illumination",
    "path",
    "mask_path",
)


def with_partners(batch: dict) -> dict:
    """Append the partners the data module attached (``batch["pair"]``) as extra samples.

    The paired data module (``data.pairs=illumination|view|mixed``) gives each sample one partner
    of the same object under another condition; as extra rows of the batch, the in-batch pair
    search below finds them. A batch without ``pair`` is returned unchanged.
    """
    pair = batch.get("pair")
    if not pair:
        return batch
    merged = dict(batch)
    merged.pop("pair")
    merged.pop("pair_type", None)
    for key in PAIR_FIELDS:
        if key in batch and key in pair:
            a, b = batch[key], pair[key]
            merged[key] = torch.cat([a, b]) if isinstance(a, Tensor) else list(a) + list(b)
    return merged


def _pairs(keys: list[tuple], differs: list[str]) -> tuple[Tensor, Tensor]:
    first: dict[tuple, int] = {}
    a, b = [], []
    for i, key in enumerate(keys):
        j = first.setdefault(key, i)
        if j != i and differs[i] != differs[j]:
            a.append(j)
            b.append(i)
    return torch.tensor(a, dtype=torch.long), torch.tensor(b, dtype=torch.long)


def illumination_pairs(batch: dict) -> tuple[Tensor, Tensor]:
    keys = list(zip(batch["category"], batch["object"], batch["view"]))
    return _pairs(keys, list(batch["illumination"]))


def pose_pairs(batch: dict) -> tuple[Tensor, Tensor]:
    keys = list(zip(batch["category"], batch["object"]))
    return _pairs(keys, list(batch["view"]))
