"""Bad data is caught at setup, not mid-run, and skipping never changes the official split.

Fixtures are tiny M2AD-layout trees from :func:`tests.test_data_m2ad.make_m2ad` (24x24 PNGs).
"""

from __future__ import annotations

import logging
import struct
import zlib
from pathlib import Path

import pytest

from pico_lab.data.errors import DataError
from pico_lab.data.m2ad import M2ADDataModule, scan_m2ad
from pico_lab.data.records import ImageDataset
from tests.test_data_m2ad import LIGHTS, make_m2ad


@pytest.fixture
def m2ad(tmp_path) -> Path:
    return make_m2ad(tmp_path / "M2AD")


def _damage_pixels(path: Path, fix_crc: bool) -> None:
    """Overwrite the middle of the first IDAT payload; signature, IHDR and IEND stay intact.

    ``fix_crc``: recompute the chunk CRC, so only the compressed stream itself is damaged.
    """
    data = bytearray(path.read_bytes())
    at = data.index(b"IDAT")
    length = struct.unpack(">I", data[at - 4:at])[0]
    start, end = at + 4 + length // 3, at + 4 + 2 * length // 3
    data[start:end] = bytes(0xA5 ^ b for b in data[start:end])
    if fix_crc:
        data[at + 4 + length:at + 8 + length] = struct.pack(">I", zlib.crc32(bytes(data[at:at + 4 + length])))
    path.write_bytes(bytes(data))


def _sides(train, test) -> dict[tuple[str, str], str]:
    return {**{(r.category, r.object): "train" for r in train}, **{(r.category, r.object): "test" for r in test}}


@pytest.mark.parametrize("fix_crc", [False, True], ids=["crc_mismatch", "bad_deflate_stream"])
def test_damaged_pixel_data_is_one_line_at_setup(m2ad, fix_crc, caplog):
    bad = m2ad / "Cube/NG/008/A030_I01.png"  # a test image: read only after all of training
    _damage_pixels(bad, fix_crc)
    dm = M2ADDataModule(str(m2ad), num_workers=0)  # the default verify decodes at setup
    with pytest.raises(DataError) as info:
        dm.setup("fit")
    message = str(info.value)
    assert "\n" not in message and "1 problem(s)" in message, message
    assert f"{bad}: cannot decode image" in message, message

    skipping = M2ADDataModule(str(m2ad), num_workers=0, on_error="skip")
    with caplog.at_level(logging.WARNING):
        skipping.setup("fit")
    assert str(bad) in caplog.text  # the skipped image is logged by name
    records = skipping.train_records + skipping.val_records + skipping.test_records
    assert str(bad) not in {r.path for r in records}
    ImageDataset([r for r in skipping.test_records if r.object == "NG/008"], 24, 24)[0]  # the rest still loads


def test_trailing_bytes_after_iend_are_accepted_if_the_image_decodes(m2ad):
    path = m2ad / "Ring/Good/001/A060_I02.png"
    path.write_bytes(path.read_bytes() + b"appended by some tool" * 3)
    for verify in ("header", "full"):
        train, test = scan_m2ad(m2ad, verify=verify)
        assert str(path) in {r.path for r in train + test}
    record = next(r for r in train + test if r.path == str(path))
    assert ImageDataset([record], 24, 24)[0]["image"].shape == (3, 24, 24)


def test_skipping_an_object_never_moves_another_across_the_split(m2ad, caplog):
    clean = _sides(*scan_m2ad(m2ad))
    (m2ad / "Cube/Good/003b").mkdir()  # an empty Good folder, sorted among the real objects
    for image in (m2ad / "Ring/Good/002").iterdir():  # an object whose every image is damaged
        image.write_bytes(b"")
    with caplog.at_level(logging.WARNING):
        skipped = _sides(*scan_m2ad(m2ad, on_error="skip"))
    assert skipped == {key: side for key, side in clean.items() if key != ("Ring", "Good/002")}
    assert str(m2ad / "Cube/Good/003b") in caplog.text  # skipped names are logged
    assert f"Ring/Good/002 ({clean['Ring', 'Good/002']})" in caplog.text


def test_missing_ng_masks_are_a_warning_with_the_count(m2ad, caplog):
    (m2ad / "Cube/GT/008/A060_mask.png").unlink()
    (m2ad / "Ring/GT/007/A000_mask.png").unlink()
    with caplog.at_level(logging.WARNING, logger="pico_lab.data.m2ad"):
        _, test = scan_m2ad(m2ad)
    assert f"{2 * len(LIGHTS)} NG image(s) in 2 view(s) have no mask file" in caplog.text, caplog.text
    unmasked = [r for r in test if (r.category, r.object, r.view) in {("Cube", "NG/008", "A060"),
                                                                      ("Ring", "NG/007", "A000")}]
    assert len(unmasked) == 2 * len(LIGHTS) and all(r.label == 0 and r.object_label == 1 for r in unmasked)
