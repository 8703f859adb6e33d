"""A tiny synthetic datamodule made in memory: the smoke-test fixture.

Normal images are smooth stripe textures whose phase and orientation vary with a "view"
and whose brightness varies with an "illumination"; anomalous images carry a bright square.
Every batch has the named fields of :mod:`pico_lab.data.batch`, so the whole pipeline
(model, evaluator, metrics) runs on it exactly as on M2AD-layout data.
"""

from __future__ import annotations

import math

import lightning as L
import torch
from torch.utils.data import Dataset
from torchdata.stateful_dataloader import StatefulDataLoader

from pico_lab.data.sampling import EpochShuffleSampler, ShardSampler
from pico_lab.registry import register


class SyntheticAnomalyDataset(Dataset):
    """Stripe textures; ``anomalous`` objects get a square defect on every other view."""

    def __init__(
        self,
        num_objects: int,
        anomalous_fraction: float,
        views: int,
        illuminations: int,
        image_size: int,
        categories: tuple[str, ...],
        seed: int,
    ) -> None:
        generator = torch.Generator().manual_seed(seed)
        self.samples: list[dict] = []
        size = image_size
        yy, xx = torch.meshgrid(torch.linspace(0, 1, size), torch.linspace(0, 1, size), indexing="ij")
        num_bad = int(round(num_objects * anomalous_fraction))
        for ci, category in enumerate(categories):
            for oi in range(num_objects):
                is_bad = oi < num_bad
                base = torch.rand(3, generator=generator) * 0.4 + 0.3
                freq = 4.0 + 2.0 * ci + torch.rand(1, generator=generator).item()
                obj = f"{'NG' if is_bad else 'Good'}_{oi:03d}"
                for v in range(views):
                    angle = v * math.pi / views
                    stripes = torch.sin(2 * torch.pi * freq * (xx * math.cos(angle) + yy * math.sin(angle)))
                    for i in range(illuminations):
                        gain = 0.7 + 0.3 * i / max(illuminations - 1, 1)
                        image = (base[:, None, None] * (1 + 0.3 * stripes) * gain).clamp(0, 1)
                        mask = torch.zeros(1, size, size)
                        if is_bad and v % 2 == 0:
                            half = size // 8
                            cy, cx = (torch.randint(half, size - half, (2,), generator=generator)).tolist()
                            mask[:, cy - half : cy + half, cx - half : cx + half] = 1.0
                            image = torch.where(mask.bool(), torch.ones_like(image), image)
                        self.samples.append(
                            {
                                "image": image,
                                "mask": mask,
                                "label": torch.tensor(int(mask.any())),
                                "object_label": torch.tensor(int(is_bad)),
                                "category": category,
                                "object": obj,
                                "view": f"A{v * 360 // views:03d}",
                                "illumination": f"I{i + 1:02d}",
                                "path": f"synthetic://{category}/{obj}/A{v:03d}_I{i + 1:02d}",
                                "mask_path": "",
                            }
                        )

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> dict:
        return self.samples[index]


@register("datamodule", "synthetic")
class SyntheticDataModule(L.LightningDataModule):
    """Train on normal objects only; validate on held-out normals; test on normal + anomalous."""

    def __init__(
        self,
        image_size: int = 32,
        categories: tuple[str, ...] = ("stripes", "waves"),
        train_objects: int = 4,
        val_objects: int = 2,
        test_objects: int = 4,
        views: int = 4,
        illuminations: int = 2,
        batch_size: int = 8,
        num_workers: int = 0,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        self.categories = tuple(categories)

    def setup(self, stage: str | None = None) -> None:
        h = self.hparams
        common = dict(views=h.views, illuminations=h.illuminations, image_size=h.image_size, categories=self.categories)
        self.train_set = SyntheticAnomalyDataset(h.train_objects, 0.0, seed=h.seed, **common)
        self.val_set = SyntheticAnomalyDataset(h.val_objects, 0.0, seed=h.seed + 1, **common)
        self.test_set = SyntheticAnomalyDataset(h.test_objects, 0.5, seed=h.seed + 2, **common)

    def _loader(self, dataset: Dataset, shuffle: bool) -> StatefulDataLoader:
        # Stateful, with an order that depends only on (seed, epoch): a mid-epoch resume replays
        # exactly the batches an uninterrupted run sees (pico_lab.data.sampling).
        sampler = ShardSampler(len(dataset))
        if shuffle:  # on a resumed run the loader is built before Lightning's first set_epoch call
            sampler = EpochShuffleSampler(len(dataset), self.hparams.seed)
            sampler.set_epoch(self.trainer.current_epoch if self.trainer is not None else 0)
        return StatefulDataLoader(
            dataset, batch_size=self.hparams.batch_size, sampler=sampler, num_workers=self.hparams.num_workers
        )

    def train_dataloader(self) -> StatefulDataLoader:
        return self._loader(self.train_set, shuffle=True)

    def fit_dataloader(self) -> StatefulDataLoader:
        """One ordered pass over the training split (training-free models' fit)."""
        return self._loader(self.train_set, shuffle=False)

    def val_dataloader(self) -> StatefulDataLoader:
        return self._loader(self.val_set, shuffle=False)

    def test_dataloader(self) -> StatefulDataLoader:
        return self._loader(self.test_set, shuffle=False)
