"""A shuffle whose order depends only on (seed, epoch): exact mid-epoch resumption.

torchdata's ``StatefulDataLoader`` restores the position inside the current epoch, but with a
plain shuffled loader the next epoch's order after a restore differs from an uninterrupted run.
Here epoch ``e`` uses ``randperm(n)`` from a generator seeded with ``(seed, e)``; Lightning calls
``set_epoch`` at every epoch start (as for ``DistributedSampler``) and the stateful loader
fast-forwards within the epoch, so a resumed run sees exactly the batches of an uninterrupted one.
"""

from __future__ import annotations

from collections.abc import Iterator

import torch
from torch.utils.data import Sampler


class EpochShuffleSampler(Sampler[int]):
    def __init__(self, num_samples: int, seed: int = 0) -> None:
        self.num_samples, self.seed, self.epoch = num_samples, seed, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __iter__(self) -> Iterator[int]:
        generator = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        return iter(torch.randperm(self.num_samples, generator=generator).tolist())

    def __len__(self) -> int:
        return self.num_samples
