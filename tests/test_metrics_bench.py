"""The ``metrics`` bench suite runs and reports consistent rows (speed is measured by task=bench only)."""

from __future__ import annotations

from omegaconf import OmegaConf

from pico_lab.bench.metrics_suite import metrics_suite, synthetic_maps
from pico_lab.metrics import aupro


def test_synthetic_maps_have_about_one_and_a_half_percent_defect_pixels():
    maps, masks = synthetic_maps(120, size=64, seed=1)
    assert maps.shape == masks.shape == (120, 64, 64)
    assert 0.005 < masks.mean() < 0.03
    assert 0.3 < aupro(maps, masks) < 1.0  # defects are visible but not trivially separable


def test_metrics_suite_rows():
    cfg = OmegaConf.create({"bench": {"repeats": 1, "metrics": {"num_maps": 24, "size": 64}}})
    rows = metrics_suite(cfg)
    by_name = {r["name"]: r for r in rows}
    assert all(r["suite"] == "metrics" and r["maps"] == "24x64x64" for r in rows)
    exact = by_name["AUPRO exact (float32) value"]["value"]
    legacy = by_name["AUPRO legacy (200 thresholds, float32) value"]["value"]
    assert by_name["AUPRO legacy - exact (float32)"]["value"] == round(legacy - exact, 6)
    assert abs(legacy - exact) < 0.05
    assert abs(by_name["AUPRO exact (float16) value"]["value"] - exact) < 1e-3
    assert by_name["AUPRO legacy time / exact time (float32)"]["unit"] == "x"
