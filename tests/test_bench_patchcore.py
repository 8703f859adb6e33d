"""anomalib's PatchCore on our weights (bench extra) and the ``patchcore`` bench suite."""

from __future__ import annotations

import pytest
import torch
from omegaconf import OmegaConf

from pico_lab import registry
from pico_lab.backbones.efficientnet_lite import EfficientNetLite0
from pico_lab.bench.patchcore_suite import patchcore_side_by_side


def test_anomalib_extractor_features_equal_ours():
    pytest.importorskip("anomalib")
    from baselines.anomalib.patchcore import build_anomalib_patchcore

    theirs = build_anomalib_patchcore()
    ours = EfficientNetLite0(layers=[2, 3], precision="fp32", channels_last=False)
    images = torch.rand(2, 3, 224, 224, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        mine = ours(images)
        features = theirs.feature_extractor((images - 0.5) / 0.5)
    for a, b in zip(mine, features.values()):
        assert a.shape == b.shape and (a - b).abs().max().item() < 1e-4


def test_patchcore_suite_times_fit_and_inference(tmp_path):
    assert "patchcore" in registry.names("bench")
    cache = OmegaConf.create({"output_dir": str(tmp_path), "cache_dir": str(tmp_path / "cache")})
    cfg = OmegaConf.create({"paths": cache, "bench": {"rounds": 1, "patchcore": {"train_images": 4, "test_images": 2}}})
    rows = patchcore_side_by_side(cfg)
    names = [r["name"] for r in rows]
    assert "ours: fit (features + coreset)" in names and "ours: inference" in names
    assert all(r["value"] > 0 for r in rows if r["unit"] in ("s", "img/s"))
