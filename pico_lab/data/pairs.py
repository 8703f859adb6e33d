"""Pairs for invariance losses (DIR, Retinex): the same object seen under two conditions.

``illumination``: the same (object, view) under two different illuminations — spatially aligned,
so features can be compared token-wise. ``view``: the same object (and illumination) from two
different views — not aligned, compare pooled features. ``mixed``: either, chosen per sample.
Each item is the anchor's fields plus ``pair`` (the partner's fields) and ``pair_type``; the
default collate stacks the nested dict, so ``batch["pair"]["image"]`` is (B, 3, H, W).

Partners are drawn per batch by :class:`PairBatchSampler`, never from an image already in the batch, so a
batch of ``n`` anchors is ``2n`` distinct images whenever the data allows it (the models read anchors and
partners as one batch: :func:`pico_lab.data.batch_pairs.with_partners`).
"""

from __future__ import annotations

import logging
from collections import defaultdict
from collections.abc import Iterator

import torch
from torch.utils.data import Dataset, Sampler

from pico_lab.data.errors import DataError
from pico_lab.data.records import ImageDataset

log = logging.getLogger(__name__)

PAIR_MODES = ("illumination", "view", "mixed")


class PairedDataset(Dataset):
    """Wraps an :class:`ImageDataset`; item ``(i, j, kind)`` is record ``i`` with record ``j`` as its partner.

    The (anchor, partner, kind) triples come from :class:`PairBatchSampler`.
    """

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
        kinds = self.kinds()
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

    def kinds(self) -> tuple[str, ...]:
        return ("illumination", "view") if self.mode == "mixed" else (self.mode,)

    def partners(self, index: int, kind: str) -> list[int]:
        return self._partners[kind][index]

    def __getitem__(self, key: tuple[int, int, str]) -> dict:
        index, partner, kind = key
        item = self.base[index]
        item["pair"] = self.base[partner]
        item["pair_type"] = kind
        return item


class PairBatchSampler(Sampler[list[tuple[int, int, str]]]):
    """Batches of ``anchors_per_batch`` anchors, each with a partner that is not yet in the batch.

    Anchors come from ``anchors`` (a sampler: the epoch shuffle for training, the fixed order for
    validation); for each anchor a condition (``mixed``: light or view, uniformly among those it has) and a
    partner of it are drawn from a generator seeded with ``(seed, epoch)``, so the batches depend only on
    them (exact mid-epoch resumption replays them). Only when every partner of an anchor is already in the
    batch does a partner repeat (counted in ``repeats``; logged once per epoch with ``warn_repeats``: the
    validation loader's anchors come in file order, objects together, so its repeats are expected).

    The anchors sampler is ``.sampler``, as in torch's ``BatchSampler``, because that is where Lightning calls
    ``set_epoch`` (``loader.batch_sampler.sampler``); the epoch of the partner draws is read from it, so
    anchor order and partners follow the epoch Lightning sets. A sampler without an epoch (validation's fixed
    order) keeps epoch 0: fixed partners.
    """

    def __init__(
        self, dataset: PairedDataset, anchors: Sampler[int], anchors_per_batch: int, seed: int, drop_last: bool,
        warn_repeats: bool = True,
    ) -> None:
        if anchors_per_batch < 1:
            raise ValueError(f"PairBatchSampler needs at least one anchor per batch, got {anchors_per_batch}")
        self.dataset, self.sampler, self.anchors_per_batch = dataset, anchors, int(anchors_per_batch)
        self.seed, self.drop_last, self.repeats = int(seed), bool(drop_last), 0
        self.warn_repeats = warn_repeats

    @property
    def epoch(self) -> int:
        return getattr(self.sampler, "epoch", 0)

    def set_epoch(self, epoch: int) -> None:
        if hasattr(self.sampler, "set_epoch"):
            self.sampler.set_epoch(epoch)

    def __len__(self) -> int:
        n, b = len(self.sampler), self.anchors_per_batch
        return n // b if self.drop_last else -(-n // b)

    def _partner(self, anchor: int, used: set[int], generator: torch.Generator) -> tuple[int, str, bool]:
        kinds = [k for k in self.dataset.kinds() if self.dataset.partners(anchor, k)]
        order = torch.randperm(len(kinds), generator=generator).tolist()
        for kind in (kinds[i] for i in order):
            free = [j for j in self.dataset.partners(anchor, kind) if j not in used]
            if free:
                return free[int(torch.randint(len(free), (1,), generator=generator))], kind, False
        kind = kinds[order[0]]
        options = self.dataset.partners(anchor, kind)
        return options[int(torch.randint(len(options), (1,), generator=generator))], kind, True

    def __iter__(self) -> Iterator[list[tuple[int, int, str]]]:
        epoch = self.epoch  # read once: a set_epoch during the pass must not relabel it
        generator = torch.Generator().manual_seed(self.seed * 1_000_003 + epoch + 7_919)
        anchors = list(self.sampler)
        repeats = 0
        for start in range(0, len(self) * self.anchors_per_batch, self.anchors_per_batch):
            chunk = anchors[start : start + self.anchors_per_batch]
            used = set(chunk)
            batch = []
            for anchor in chunk:
                partner, kind, repeated = self._partner(anchor, used, generator)
                repeats += repeated
                used.add(partner)
                batch.append((anchor, partner, kind))
            yield batch
        self.repeats = repeats
        if repeats and self.warn_repeats:
            log.warning("pairs: %d partner(s) in epoch %d repeat an image of their batch (too few partners)",
                        repeats, epoch)
