"""The ``training_scale`` bench suite (training cost vs data and vs tokens) runs and reports its rows.

Tiny settings (28 / 56 px: 4 / 16 tokens, batches of 2); speed is reported by task=bench only.
"""

from __future__ import annotations

import pytest
from omegaconf import OmegaConf

from pico_lab import registry
from pico_lab.bench.training_scale_suite import DECODERS, training_scale
from pico_lab.configs import compose_config


def test_defaults_time_1_2_4x_data_and_224_vs_448_px():
    composed = compose_config(["task=bench"])
    settings = composed.bench.training_scale
    assert list(settings.data_multiples) == [1, 2, 4] and list(settings.sizes) == [224, 448]
    assert "training_scale" in registry.names("bench")


def _consistent(ratio: float, top: float, bottom: float, half_step: float) -> bool:
    """``ratio`` (rounded to 0.01) agrees with top / bottom, both shown rounded to ± ``half_step``."""
    low = (top - half_step) / (bottom + half_step)
    high = (top + half_step) / max(bottom - half_step, 1e-12)
    return low - 0.005 <= ratio <= high + 0.005


@pytest.mark.slow
def test_training_scale_rows(tmp_path):
    tiny = {
        "base_batches": 1,
        "batch_size": 2,
        "data_size": 28,
        "data_multiples": [1, 2],
        "sizes": [28, 56],
        "token_batches": 1,
        "token_batch_size": 2,
    }
    cache_dir = compose_config([]).paths.cache_dir
    cfg = OmegaConf.create(
        {"paths": {"output_dir": str(tmp_path), "cache_dir": cache_dir}, "bench": {"training_scale": tiny}}
    )
    rows = training_scale(cfg)
    by_name = {r["name"]: r for r in rows}
    assert len(by_name) == len(rows) == 2 * (2 * 2 + 1) + 2 * (2 * 2 + 2)
    assert all(r["suite"] == "training_scale" and r["value"] > 0 for r in rows)
    for label, _ in DECODERS:
        one = by_name[f"{label}: training pass over 1× data (1 batches of 2, 28 px), time"]["value"]
        two = by_name[f"{label}: training pass over 2× data (2 batches of 2, 28 px), time"]["value"]
        ratio = by_name[f"{label}: training time 2× data / 1× data"]
        assert _consistent(ratio["value"], two, one, half_step=0.005) and ratio["unit"].startswith("ratio (2 ")
        for part in ("whole step", "bottleneck + decoder alone"):
            small = by_name[f"{label}: training step at 28 px (4 tokens), {part}"]
            large = by_name[f"{label}: training step at 56 px (16 tokens), {part}"]
            assert small["unit"] == large["unit"] == "ms/sample"
            token_ratio = by_name[f"{label}: training time per sample 56 px / 28 px (4× tokens), {part}"]
            assert _consistent(token_ratio["value"], large["value"], small["value"], half_step=0.05)
