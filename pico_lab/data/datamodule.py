"""The LightningDataModule shared by the record-based readers (M2AD layout, MVTec-style folders).

Subclasses implement :meth:`RecordDataModule.build_splits` (train / val / test record lists); this
class turns them into loaders. Validation objects are drawn from the *training* objects (never from test), so
thresholds and early stopping never see test data. ``pairs`` makes the train and validation loaders yield invariance
pairs (:mod:`pico_lab.data.pairs`). A reader with an illumination split
(:meth:`RecordDataModule.illumination_split`) keeps only the training lights in train and validation, after the
object split: everything fitted or calibrated reads those loaders, and only the test split holds held-out lights.
``batch_size`` counts the images of one optimiser step, partners included: with pairs a batch is ``batch_size / 2``
anchors + as many distinct partners, without pairs ``batch_size`` images; the last incomplete training batch of an
epoch is dropped.
"""

from __future__ import annotations

import logging
import random
from collections import defaultdict

import lightning as L
from torch.utils.data import Dataset
from torchdata.stateful_dataloader import StatefulDataLoader

from pico_lab.data.errors import DataError
from pico_lab.data.pairs import PAIR_MODES, PairBatchSampler, PairedDataset
from pico_lab.data.records import ImageDataset, SampleRecord
from pico_lab.data.sampling import EpochShuffleSampler, ShardSampler

log = logging.getLogger(__name__)


def split_validation(
    records: list[SampleRecord], fraction: float, seed: int
) -> tuple[list[SampleRecord], list[SampleRecord]]:
    """Move ``fraction`` of each class's training objects (at least one, if the class has two) to val."""
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {fraction}")
    if fraction == 0.0:
        return records, []
    by_class: dict[str, set[str]] = defaultdict(set)
    for r in records:
        by_class[r.category].add(r.object)
    val_objects: set[tuple[str, str]] = set()
    for category, objects in sorted(by_class.items()):
        names = sorted(objects)
        if len(names) < 2:
            log.warning("class %s has %d training object(s): none moved to validation", category, len(names))
            continue
        random.Random(f"{seed}:{category}").shuffle(names)
        count = min(len(names) - 1, max(1, round(fraction * len(names))))
        val_objects.update((category, n) for n in names[:count])
    train = [r for r in records if (r.category, r.object) not in val_objects]
    val = [r for r in records if (r.category, r.object) in val_objects]
    return train, val


class RecordDataModule(L.LightningDataModule):
    """Loaders over record lists; every argument is a YAML key of the data config."""

    def __init__(
        self,
        image_size: int | list[int] = 256,
        mask_size: int | list[int] = 256,
        batch_size: int = 16,
        eval_batch_size: int | None = None,
        num_workers: int = 2,
        pin_memory: bool = False,
        val_fraction: float = 0.1,
        val_seed: int = 0,
        pairs: str | None = None,
        shuffle_seed: int = 0,
    ) -> None:
        super().__init__()
        if pairs is not None and pairs not in PAIR_MODES:
            raise ValueError(f"data.pairs must be null or one of {PAIR_MODES}, got {pairs!r}")
        if pairs is not None and (batch_size < 2 or batch_size % 2):
            raise ValueError(
                f"data.batch_size counts images per step, partners included: with data.pairs={pairs} it must be "
                f"even (anchors + as many partners), got {batch_size}"
            )
        self.image_size = tuple(image_size) if isinstance(image_size, (list, tuple)) else image_size
        self.mask_size = tuple(mask_size) if isinstance(mask_size, (list, tuple)) else mask_size
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size or batch_size
        self.num_workers = num_workers
        self.pin_memory = pin_memory
        self.val_fraction = val_fraction
        self.val_seed = val_seed
        self.pairs = pairs
        self.shuffle_seed = shuffle_seed
        self.train_records: list[SampleRecord] = []
        self.val_records: list[SampleRecord] = []
        self.test_records: list[SampleRecord] = []

    # subclasses ---------------------------------------------------------------
    def build_splits(self) -> tuple[list[SampleRecord], list[SampleRecord]]:  # pragma: no cover - abstract
        """(train records, test records) of the official split."""
        raise NotImplementedError

    def describe(self) -> str:
        return type(self).__name__

    def illumination_split(self) -> dict[str, list[str]] | None:
        """``{"train": [...], "heldout": [...]}``: the lights training, validation and every fit read, and the lights
        only the test split adds (in the configured order); None when the data have no such split (the default)."""
        return None

    # lightning ----------------------------------------------------------------
    def setup(self, stage: str | None = None) -> None:
        if self.train_records or self.test_records:
            return
        train, test = self.build_splits()
        if not train:
            raise DataError(f"{self.describe()}: the training split is empty (no normal training objects found)")
        if not test:
            raise DataError(f"{self.describe()}: the test split is empty (no test objects found)")
        self.train_records, self.val_records = split_validation(train, self.val_fraction, self.val_seed)
        self.test_records = test
        split = self.illumination_split()
        if split is not None:  # after the object split, so the objects are the full set's
            seen = set(split["train"])
            self.train_records = [r for r in self.train_records if r.illumination in seen]
            self.val_records = [r for r in self.val_records if r.illumination in seen]
            if not self.train_records:
                raise DataError(f"{self.describe()}: no training image under data.train_illuminations="
                                f"[{', '.join(split['train'])}]")
            log.info("%s: train and validation under %s only; test under %s (training lights) + %s (held out)",
                     self.describe(), ", ".join(split["train"]), ", ".join(split["train"]),
                     ", ".join(split["heldout"]))
        log.info(
            "%s: %d train, %d val, %d test images", self.describe(), len(self.train_records), len(self.val_records),
            len(self.test_records),
        )

    def dataset(self, records: list[SampleRecord]) -> ImageDataset:
        return ImageDataset(records, self.image_size, self.mask_size)

    def _loader(self, dataset: Dataset, shuffle: bool, batch_size: int, paired: bool = False) -> StatefulDataLoader:
        # As the synthetic datamodule: a stateful loader whose order depends only on (seed, epoch), so
        # a mid-epoch resume replays the batches of an uninterrupted run; DDP shards without padding.
        sampler = ShardSampler(len(dataset))
        if shuffle:  # on a resumed run the loader is built (and started) before Lightning's first set_epoch call
            sampler = EpochShuffleSampler(len(dataset), self.shuffle_seed)
            sampler.set_epoch(self.trainer.current_epoch if self.trainer is not None else 0)
        loader_args = dict(num_workers=self.num_workers, pin_memory=self.pin_memory,
                           persistent_workers=self.num_workers > 0)
        if paired:
            dataset = PairedDataset(dataset, self.pairs)
            batches = PairBatchSampler(dataset, sampler, max(1, batch_size // 2),
                                       seed=self.shuffle_seed if shuffle else self.val_seed, drop_last=shuffle,
                                       warn_repeats=shuffle)
            # Lightning sets each epoch on batches.sampler, the anchor shuffle, which the partner draws follow
            return StatefulDataLoader(dataset, batch_sampler=batches, **loader_args)
        return StatefulDataLoader(dataset, batch_size=batch_size, sampler=sampler, drop_last=shuffle, **loader_args)

    def train_dataloader(self) -> StatefulDataLoader:
        return self._loader(self.dataset(self.train_records), shuffle=True, batch_size=self.batch_size,
                            paired=self.pairs is not None)

    def fit_dataloader(self) -> StatefulDataLoader:
        """One ordered pass over the training split without partners (training-free models' fit)."""
        return self._loader(self.dataset(self.train_records), shuffle=False, batch_size=self.eval_batch_size)

    def val_dataloader(self) -> StatefulDataLoader | list:
        if not self.val_records:
            return []
        # Paired as training (fixed partners), so the validation loss is the training objective.
        return self._loader(self.dataset(self.val_records), shuffle=False, batch_size=self.eval_batch_size,
                            paired=self.pairs is not None)

    def test_dataloader(self) -> StatefulDataLoader:
        return self._loader(self.dataset(self.test_records), shuffle=False, batch_size=self.eval_batch_size)

    def predict_dataloader(self) -> StatefulDataLoader:
        return self.test_dataloader()
