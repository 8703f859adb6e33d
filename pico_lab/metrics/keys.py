"""Stable integer keys for string fields, so that grouping survives DDP state sync.

Metric states must be tensors; ``object`` and ``view`` are strings. Each rank hashes them the
same way (BLAKE2b, 8 bytes), so keys from different processes agree without a shared vocabulary.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

import numpy as np

_SEP = "\x1f"  # unit separator: cannot occur in file or folder names


def stable_key(*parts: str) -> int:
    """A signed 64-bit key of the joined ``parts`` (the same in every process and run)."""
    digest = hashlib.blake2b(_SEP.join(parts).encode("utf-8"), digest_size=8).digest()
    return int.from_bytes(digest, "little", signed=True)


def stable_keys(*columns: Sequence[str]) -> np.ndarray:
    """Row-wise :func:`stable_key` of equally long string columns, as int64."""
    lengths = {len(c) for c in columns}
    if len(lengths) > 1:
        raise ValueError(f"string columns differ in length: {sorted(lengths)}")
    count = lengths.pop() if lengths else 0
    return np.fromiter((stable_key(*row) for row in zip(*columns)), dtype=np.int64, count=count)
