"""Hostile inputs: fuzzed files and names never crash beyond the documented errors; NaN stops training."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pico_lab.data.errors import DataError
from pico_lab.data.files import FileCheckError, png_size
from pico_lab.data.m2ad import IMAGE_NAME, MASK_NAME
from pico_lab.data.records import read_mask, read_rgb
from pico_lab.models.base import AnomalyModel, WeightedLoss
from pico_lab.models.module import AnomalyModule

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _png(rng: np.random.Generator) -> bytes:
    import cv2

    return cv2.imencode(".png", (rng.random((9, 7, 3)) * 255).astype(np.uint8))[1].tobytes()


@FUZZ
@given(data=st.data())
def test_image_reader_fuzz_only_raises_documented_errors(tmp_path, data):
    good = _png(np.random.default_rng(0))
    mode = data.draw(st.sampled_from(["random", "truncate", "flip", "empty"]))
    if mode == "random":
        blob = data.draw(st.binary(max_size=300))
    elif mode == "truncate":
        blob = good[: data.draw(st.integers(0, len(good) - 1))]
    elif mode == "flip":
        i = data.draw(st.integers(0, len(good) - 1))
        blob = good[:i] + bytes([good[i] ^ data.draw(st.integers(1, 255))]) + good[i + 1 :]
    else:
        blob = b""
    path = tmp_path / "x.png"
    path.write_bytes(blob)
    try:
        width, height = png_size(path)
        assert width > 0 and height > 0
    except FileCheckError as err:
        assert err.kind in {"empty_file", "unreadable", "truncated"} and str(err)
    for reader in (read_rgb, read_mask):
        try:
            out = reader(str(path))
            assert out.ndim in (2, 3) and out.size > 0
        except DataError as err:
            assert str(path) in str(err)


@FUZZ
@given(name=st.text(max_size=20))
def test_m2ad_name_parser_fuzz(name):
    match = IMAGE_NAME.match(name)
    if match:  # only the documented form parses, and it gives the fields M2AD's code reads
        assert name == f"A{match.group(1)}_I{match.group(2)}.png"
        assert match.group(1) == name[1:4] and match.group(2) == name[6:8]
    mask = MASK_NAME.match(name)
    if mask:
        assert name == f"A{mask.group(1)}_mask.png"
    assert not (match and mask)


@given(view=st.integers(0, 999), light=st.integers(0, 99))
def test_m2ad_name_parser_round_trip(view, light):
    match = IMAGE_NAME.match(f"A{view:03d}_I{light:02d}.png")
    assert match and int(match.group(1)) == view and int(match.group(2)) == light


class _NaNAfter(WeightedLoss):
    def __init__(self, step: int) -> None:
        super().__init__(1.0)
        self.step = step

    def forward(self, outputs, batch, step):
        value = outputs["x"].mean()
        return value * float("nan") if step >= self.step else value


class _Tiny(AnomalyModel):
    def __init__(self) -> None:
        super().__init__({"boom": _NaNAfter(3)})
        self.w = torch.nn.Parameter(torch.ones(1))

    def forward(self, batch):
        return {"x": batch["image"] * self.w}


def test_nan_loss_stops_training_with_step_and_loss_named():
    module = AnomalyModule(_Tiny(), optimizer=torch.optim.SGD)
    batch = {"image": torch.ones(2, 3, 4, 4)}
    assert torch.isfinite(module.training_step(batch, 0))
    module.model.losses["boom"].step = 0
    with pytest.raises(FloatingPointError, match=r"loss 'boom' is nan at step 0"):
        module.training_step(batch, 0)
