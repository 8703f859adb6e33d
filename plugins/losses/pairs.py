"""Find condition pairs inside a batch from its named fields (no extra sampler state needed).

- illumination pairs: same (category, object, view), different illumination — pixel-aligned.
- pose pairs: same (category, object), different view — not aligned, compared after pooling.
The pair-aware sampler of the data module makes sure batches contain such pairs.
"""

from __future__ import annotations

import torch
from torch import Tensor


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
