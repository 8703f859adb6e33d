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
    """Under DDP each rank takes ``perm[rank::world]`` of the same permutation, cut to equal length
    (training needs the same number of steps on every rank; at most world - 1 samples wait an epoch)."""

    def __init__(self, num_samples: int, seed: int = 0) -> None:
        self.num_samples, self.seed, self.epoch = num_samples, seed, 0
        self.rank, self.world = _rank_world()

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __iter__(self) -> Iterator[int]:
        generator = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        order = torch.randperm(self.num_samples, generator=generator).tolist()
        return iter(order[self.rank : len(self) * self.world : self.world])

    def __len__(self) -> int:
        return self.num_samples // self.world


def _rank_world() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


class ShardSampler(Sampler[int]):
    """Evaluation order split across DDP ranks as ``indices[rank::world]``: no padding, no drops.

    Lightning's DistributedSampler pads the last shard with repeated samples (so every rank has the
    same length); test metrics then need de-duplication. Here every sample is seen exactly once and
    ranks may differ by one sample, which the test loop (no collectives per step) allows.
    """

    def __init__(self, num_samples: int) -> None:
        self.num_samples = num_samples
        self.rank, self.world = _rank_world()

    def __iter__(self) -> Iterator[int]:
        return iter(range(self.rank, self.num_samples, self.world))

    def __len__(self) -> int:
        return len(range(self.rank, self.num_samples, self.world))
