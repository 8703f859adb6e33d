"""M2AD reader: official split, labels, parsing, resizing, validation split, pairs, bad input.

The fixture is an M2AD-layout tree built in ``tmp_path`` with M2AD's real naming
(``<Class>/{Good,NG,GT}/<object>/A000_I01.png``, ``A000_mask.png``) and tiny PNGs.
"""

from __future__ import annotations

import logging
import os
import random
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from pico_lab.data.errors import DataError
from pico_lab.data.m2ad import M2ADDataModule, official_split, scan_m2ad
from pico_lab.data.pairs import PairBatchSampler, PairedDataset
from pico_lab.data.records import ImageDataset
from pico_lab.data.sampling import EpochShuffleSampler

VIEWS = ("A000", "A030", "A060")
LIGHTS = ("I01", "I02")
SIZE = 24


def _png(path: Path, array: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), array)


def make_m2ad(root: Path, classes=("Cube", "Ring"), good=7, ng=3, views=VIEWS, lights=LIGHTS) -> Path:
    """Good objects 000..; NG objects numbered after them; the NG defect is visible in A000 and A030 only."""
    rng = np.random.default_rng(0)
    for cls in classes:
        for i in range(good + ng):
            status = "Good" if i < good else "NG"
            name = f"{i:03d}"
            for view in views:
                for light in lights:
                    _png(root / cls / status / name / f"{view}_{light}.png",
                         rng.integers(0, 255, (SIZE, SIZE, 3), dtype=np.uint8))
                if status == "NG":
                    mask = np.zeros((SIZE, SIZE), np.uint8)
                    if view != "A060":
                        mask[4:9, 5:12] = 255
                    _png(root / cls / "GT" / name / f"{view}_mask.png", mask)
    return root


@pytest.fixture
def m2ad(tmp_path) -> Path:
    return make_m2ad(tmp_path / "M2AD")


def test_official_split_matches_m2ad_code(m2ad):
    names = sorted(p.name for p in (m2ad / "Cube" / "Good").iterdir())
    official = sorted(os.listdir(m2ad / "Cube" / "Good"))  # as hustCYQ/M2AD gen_metadata does
    random.seed(42)
    random.shuffle(official)
    cut = int(len(official) * 0.6)
    train, test = official_split(names)
    assert train == official[:cut] and test == official[cut:]
    assert len(train) == 4 and len(test) == 3

    train_records, test_records = scan_m2ad(m2ad)
    train_objects = {(r.category, r.object) for r in train_records}
    assert {o for c, o in train_objects if c == "Cube"} == {f"Good/{n}" for n in official[:cut]}
    test_objects = {o for r in test_records if r.category == "Cube" for o in [r.object]}
    assert test_objects == {f"Good/{n}" for n in official[cut:]} | {"NG/007", "NG/008", "NG/009"}


def test_labels_views_and_illuminations(m2ad):
    _, test = scan_m2ad(m2ad)
    ng = [r for r in test if r.object.startswith("NG/")]
    assert len(ng) == 2 * 3 * len(VIEWS) * len(LIGHTS)
    for r in test:
        name = Path(r.path).name
        assert (r.view, r.illumination) == (f"A{name[1:4]}", f"I{name[6:8]}")
        assert r.object_label == int(r.object.startswith("NG/"))
        expected = int(r.object_label == 1 and r.view != "A060")  # empty mask in A060: a normal image
        assert r.label == expected, r
        if r.object_label:
            assert r.mask_path.endswith(f"GT/{r.object[3:]}/{r.view}_mask.png")


def test_dataset_resizes_image_and_mask(m2ad):
    _, test = scan_m2ad(m2ad, categories=["Ring"])
    record = next(r for r in test if r.label == 1)
    item = ImageDataset([record], image_size=32, mask_size=48)[0]
    assert item["image"].shape == (3, 32, 32) and item["image"].dtype == torch.float32
    assert 0.0 <= item["image"].min() and item["image"].max() <= 1.0
    assert item["mask"].shape == (1, 48, 48)
    assert set(item["mask"].unique().tolist()) == {0.0, 1.0}  # nearest: still binary
    raw = cv2.imread(record.path)[..., ::-1]
    resized = cv2.resize(raw, (32, 32), interpolation=cv2.INTER_LINEAR)
    assert torch.allclose(item["image"], torch.from_numpy(resized.transpose(2, 0, 1).copy()).float() / 255)
    assert item["category"] == "Ring" and item["label"].item() == 1 and item["object_label"].item() == 1


def test_class_separated_and_unified(m2ad):
    train, test = scan_m2ad(m2ad, categories=["Ring"])
    assert {r.category for r in train + test} == {"Ring"}
    train, test = scan_m2ad(m2ad)
    assert {r.category for r in train + test} == {"Cube", "Ring"}
    train, _ = scan_m2ad(m2ad, views=["A000"], illuminations=["I02"])
    assert {(r.view, r.illumination) for r in train} == {("A000", "I02")}


def test_datamodule_validation_comes_from_train_objects(m2ad):
    dm = M2ADDataModule(str(m2ad), image_size=16, mask_size=16, batch_size=4, num_workers=0, val_fraction=0.25)
    dm.setup("fit")
    objects = {split: {(r.category, r.object) for r in records}
               for split, records in (("train", dm.train_records), ("val", dm.val_records), ("test", dm.test_records))}
    assert objects["val"] and not objects["val"] & objects["test"] and not objects["val"] & objects["train"]
    official_train = {(r.category, r.object) for r in scan_m2ad(m2ad)[0]}
    assert objects["val"] | objects["train"] == official_train
    assert all(r.object_label == 0 for r in dm.val_records)
    batch = next(iter(dm.test_dataloader()))
    assert batch["image"].shape == (4, 3, 16, 16) and batch["mask"].shape == (4, 1, 16, 16)
    assert set(batch) >= {"image", "mask", "label", "object_label", "category", "object", "view", "illumination",
                          "path", "mask_path"}
    again = M2ADDataModule(str(m2ad), num_workers=0, val_fraction=0.25)
    again.setup("fit")
    assert [r.path for r in again.val_records] == [r.path for r in dm.val_records]


@pytest.mark.parametrize("mode", ["illumination", "view", "mixed"])
def test_pairs(m2ad, mode):
    train, _ = scan_m2ad(m2ad, categories=["Cube"])
    paired = PairedDataset(ImageDataset(train, 16, 16), mode)
    sampler = PairBatchSampler(paired, EpochShuffleSampler(len(paired), seed=0), 4, seed=0, drop_last=False)
    index = {r.path: i for i, r in enumerate(paired.base.records)}
    kinds, repeats = set(), 0
    for batch in DataLoader(paired, batch_sampler=sampler):
        assert batch["pair"]["image"].shape == batch["image"].shape
        used = {index[p] for p in batch["path"]}
        for i, path in enumerate(batch["pair"]["path"]):
            # a partner repeats an image of its batch only when every partner of its anchor is already there
            options = {j for k in paired.kinds() for j in paired.partners(index[batch["path"][i]], k)}
            if index[path] in used:
                repeats += 1
                assert options <= used, f"{path} repeats although a free partner existed"
            used.add(index[path])
        for i in range(len(batch["path"])):
            same_object = batch["object"][i] == batch["pair"]["object"][i]
            same_view = batch["view"][i] == batch["pair"]["view"][i]
            same_light = batch["illumination"][i] == batch["pair"]["illumination"][i]
            kind = batch["pair_type"][i]
            assert same_object and kind in ("illumination", "view")
            assert (same_view and not same_light) if kind == "illumination" else (same_light and not same_view)
            kinds.add(kind)
    assert sampler.repeats == repeats and (mode != "mixed" or repeats == 0)
    if mode == "mixed":
        assert kinds == {"illumination", "view"}
    first = [list(b) for b in sampler]
    assert first == [list(b) for b in PairBatchSampler(paired, EpochShuffleSampler(len(paired), 0), 4, 0, False)]
    sampler.set_epoch(1)
    assert [list(b) for b in sampler] != first, "anchors and partners are redrawn each epoch"


def test_pairs_without_partners_is_a_clear_error(m2ad):
    train, _ = scan_m2ad(m2ad, categories=["Cube"], illuminations=["I01"])
    with pytest.raises(DataError, match="no partner"):
        PairedDataset(ImageDataset(train), "illumination")


# ---------------------------------------------------------------------------------------------- bad input
def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


BAD_INPUTS = {
    "missing_views": (lambda r: (r / "Cube/Good/002/A030_I02.png").unlink(), "Cube/Good/002", "missing 1"),
    "unreadable": (lambda r: (r / "Cube/Good/001/A000_I01.png").write_bytes(b"not a png at all" * 4),
                   "Cube/Good/001/A000_I01.png", "not a PNG"),
    "truncated": (lambda r: _truncate(r / "Cube/NG/008/A030_I01.png"), "Cube/NG/008/A030_I01.png", "truncated"),
    "zero_byte_mask": (lambda r: (r / "Cube/GT/007/A000_mask.png").write_bytes(b""), "Cube/GT/007/A000_mask.png",
                       "empty"),
    "wrong_size_mask": (lambda r: _png(r / "Cube/GT/007/A030_mask.png", np.full((SIZE + 8, SIZE), 255, np.uint8)),
                        "Cube/GT/007/A030_mask.png", "32 but"),
    "bad_name": (lambda r: _png(r / "Cube/Good/003/A0_I1.png", np.zeros((4, 4, 3), np.uint8)),
                 "Cube/Good/003/A0_I1.png", "does not parse"),
    "stray_file": (lambda r: (r / "Cube/Good/004/notes.txt").write_text("hello"), "Cube/Good/004/notes.txt",
                   "does not parse"),
    "symlink_loop": (lambda r: os.symlink("loop", r / "Cube/Good/005/loop"), "Cube/Good/005/loop", "loop"),
    "ng_without_gt": (lambda r: [p.unlink() for p in (r / "Cube/GT/009").iterdir()] and (r / "Cube/GT/009").rmdir(),
                      "Cube/GT/009", "no GT directory"),
    "orphan_mask": (lambda r: _png(r / "Cube/GT/007/A090_mask.png", np.zeros((SIZE, SIZE), np.uint8)),
                    "Cube/GT/007/A090_mask.png", "no images of that view"),
}


SKIP_KIND = {
    'missing_views': 'missing_views',
    'unreadable': 'unreadable',
    'truncated': 'truncated',
    'zero_byte_mask': 'empty_file',
    'wrong_size_mask': 'wrong_size',
    'bad_name': 'bad_name',
    'stray_file': 'stray_file',
    'symlink_loop': 'symlink_loop',
    'ng_without_gt': 'missing_gt',
    'orphan_mask': 'orphan_mask',
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_is_one_clear_error_naming_the_file(m2ad, case):
    damage, where, words = BAD_INPUTS[case]
    damage(m2ad)
    with pytest.raises(DataError) as info:
        scan_m2ad(m2ad)
    message = str(info.value)
    assert str(m2ad / where) in message and words in message, message
    assert "data.on_error=skip" in message


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_skip_logs_a_count_and_never_mislabels(m2ad, case, caplog):
    clean_train, clean_test = scan_m2ad(m2ad)
    clean = {r.path: r for r in clean_train + clean_test}
    damage, where, _ = BAD_INPUTS[case]
    damage(m2ad)
    with caplog.at_level(logging.WARNING, logger="pico_lab.data.errors"):
        train, test = scan_m2ad(m2ad, on_error="skip")
    assert f"skipped 1 item(s) with problem '{SKIP_KIND[case]}'" in caplog.text, caplog.text
    kept = train + test
    for r in kept:  # whatever is kept carries exactly the label it has in the undamaged set
        assert clean[r.path] == r
    assert len(kept) >= len(clean) - 2 * len(VIEWS) * len(LIGHTS)
    bad = str(m2ad / where)
    assert not any(r.path == bad or r.mask_path == bad for r in kept)


def test_wrong_size_mask_skip_drops_the_view_instead_of_labelling_it_normal(m2ad):
    _png(m2ad / "Cube/GT/007/A030_mask.png", np.full((SIZE + 8, SIZE), 255, np.uint8))
    _, test = scan_m2ad(m2ad, on_error="skip")
    assert not [r for r in test if r.category == "Cube" and r.object == "NG/007" and r.view == "A030"]
    assert len([r for r in test if r.category == "Cube" and r.object == "NG/007"]) == 2 * len(LIGHTS)


def test_missing_class_and_empty_split_are_errors(m2ad, tmp_path):
    with pytest.raises(DataError, match=r"class directory .*Doll does not exist"):
        scan_m2ad(m2ad, categories=["Doll"])
    with pytest.raises(DataError, match="does not exist"):
        scan_m2ad(tmp_path / "nowhere")
    tiny = make_m2ad(tmp_path / "tiny", classes=("Cube",), good=1, ng=1)  # int(0.6 * 1) = 0 train objects
    dm = M2ADDataModule(str(tiny), num_workers=0)
    with pytest.raises(DataError, match="training split is empty"):
        dm.setup("fit")


def test_require_masks(m2ad):
    (m2ad / "Cube/GT/008/A060_mask.png").unlink()
    _, test = scan_m2ad(m2ad)  # M2AD's rule: no mask file -> a normal image
    assert all(r.label == 0 for r in test if r.object == "NG/008" and r.view == "A060" and r.category == "Cube")
    with pytest.raises(DataError, match=r"GT/008: no mask for view\(s\) \['A060'\]"):
        scan_m2ad(m2ad, require_masks=True)


def test_verify_full_catches_a_corrupt_body(m2ad):
    path = m2ad / "Ring/Good/000/A000_I01.png"
    data = bytearray(path.read_bytes())
    data[40:80] = bytes(40)  # corrupt the IDAT payload; signature, header and trailer stay valid
    path.write_bytes(bytes(data))
    scan_m2ad(m2ad)  # the header check cannot see it
    with pytest.raises(DataError, match="cannot decode image"):
        scan_m2ad(m2ad, verify="full")
