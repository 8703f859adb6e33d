"""MVTec-style folder reader: labels, masks, validation split and bad input."""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

from pico_lab.data.errors import DataError
from pico_lab.data.folder import FolderDataModule, scan_folder


def _png(path: Path, array: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), array)


@pytest.fixture
def mvtec(tmp_path) -> Path:
    root = tmp_path / "mvtec"
    rng = np.random.default_rng(1)
    for i in range(5):
        _png(root / "bottle/train/good" / f"{i:03d}.png", rng.integers(0, 255, (20, 20, 3), dtype=np.uint8))
    for i in range(2):
        _png(root / "bottle/test/good" / f"{i:03d}.png", rng.integers(0, 255, (20, 20, 3), dtype=np.uint8))
        _png(root / "bottle/test/broken" / f"{i:03d}.png", rng.integers(0, 255, (20, 20, 3), dtype=np.uint8))
        mask = np.zeros((20, 20), np.uint8)
        mask[2:6, 3:9] = 255
        _png(root / "bottle/ground_truth/broken" / f"{i:03d}_mask.png", mask)
    return root


def test_folder_labels_and_masks(mvtec):
    train, test = scan_folder(mvtec)
    assert len(train) == 5 and all(r.label == 0 and r.object.startswith("train/") for r in train)
    broken = [r for r in test if r.object.startswith("broken/")]
    assert len(broken) == 2 and all(r.label == 1 and r.object_label == 1 for r in broken)
    assert all(r.mask_path.endswith(f"ground_truth/broken/{Path(r.path).stem}_mask.png") for r in broken)
    assert all(r.label == 0 and not r.mask_path for r in test if r.object.startswith("good/"))
    dm = FolderDataModule(str(mvtec), image_size=16, mask_size=16, batch_size=8, num_workers=0, val_fraction=0.4)
    dm.setup("fit")
    assert len(dm.val_records) == 2 and len(dm.train_records) == 3
    batch = next(iter(dm.test_dataloader()))
    assert batch["mask"].shape == (4, 1, 16, 16) and batch["label"].sum().item() == 2
    assert batch["mask"][batch["label"] == 1].sum() > 0 and batch["mask"][batch["label"] == 0].sum() == 0


def test_folder_bad_input(mvtec, caplog):
    (mvtec / "bottle/ground_truth/broken/001_mask.png").unlink()
    (mvtec / "bottle/test/good/readme.txt").write_text("x")
    with pytest.raises(DataError) as info:
        scan_folder(mvtec)
    text = str(info.value)
    assert "2 problem(s)" in text and "001_mask.png" in text and "readme.txt" in text
    with caplog.at_level(logging.WARNING):
        _, test = scan_folder(mvtec, on_error="skip")
    assert "missing_mask" in caplog.text and "stray_file" in caplog.text
    assert [Path(r.path).name for r in test if r.object.startswith("broken/")] == ["000.png"]
    with pytest.raises(DataError, match="train/good does not exist"):
        scan_folder(mvtec, categories=["cable"])
