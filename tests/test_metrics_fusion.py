"""Object and view fusion on a hand-made M2AD-like set whose fused scores are worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from sklearn.metrics import roc_auc_score

from pico_lab.metrics import EvaluationSettings, MetricInputError, ObjectAUROC, ScoreMetric, ViewAUROC, m2ad_suite

# object -> view -> (label of the view's images, scores under illuminations I01..I03)
HAND_SET = {
    "Good_01": {"A000": (0, [0.1, 0.2, 0.3]), "A030": (0, [0.4, 0.4, 0.4])},
    "NG_02": {"A000": (1, [0.9, 0.6, 0.3]), "A030": (0, [0.1, 0.1, 0.1])},  # defect hidden at A030
    "Good_03": {"A000": (0, [0.5, 0.5, 0.5]), "A030": (0, [0.2, 0.2, 0.2])},
}


def hand_batch() -> dict:
    rows = [
        (obj, view, f"I{i + 1:02d}", label, score)
        for obj, views in HAND_SET.items()
        for view, (label, scores) in views.items()
        for i, score in enumerate(scores)
    ]
    n = len(rows)
    maps = torch.zeros(n, 1, 4, 4)
    masks = torch.zeros(n, 1, 4, 4)
    for k, (_, _, _, label, score) in enumerate(rows):
        maps[k, 0, 1, 1] = score  # one informative pixel per image
        if label:
            masks[k, 0, 1, 1] = 1.0
    return {
        "category": ["Bird"] * n,
        "object": [r[0] for r in rows],
        "view": [r[1] for r in rows],
        "illumination": [r[2] for r in rows],
        "label": torch.tensor([r[3] for r in rows]),
        "object_label": torch.tensor([int(r[0].startswith("NG")) for r in rows]),
        "pred_score": torch.tensor([r[4] for r in rows], dtype=torch.float64),
        "anomaly_map": maps,
        "mask": masks,
    }


def test_object_scores_are_means_of_image_scores():
    metric = ObjectAUROC(bootstrap_samples=0)
    metric.update(hand_batch())
    fused = metric.arrays().objects
    # by hand: Good_01 = 1.8 / 6 = 0.30, NG_02 = 2.1 / 6 = 0.35, Good_03 = 2.1 / 6 = 0.35 (a tie)
    by_score = sorted(zip(fused.score.round(12), fused.label))
    assert by_score == [(0.3, 0), (0.35, 0), (0.35, 1)]
    # one positive (0.35) above one negative and tied with the other: (1 + 0.5) / 2
    assert metric.compute() == {"O-AUROC": 0.75}


def test_geometric_object_mean():
    metric = ObjectAUROC(bootstrap_samples=0, object_reduction="geometric")
    metric.update(hand_batch())
    fused = metric.arrays().objects
    ng = (0.9 * 0.6 * 0.3 * 0.1**3) ** (1 / 6)
    good_01 = (0.1 * 0.2 * 0.3 * 0.4**3) ** (1 / 6)
    good_03 = (0.5**3 * 0.2**3) ** (1 / 6)
    np.testing.assert_allclose(sorted(fused.score), sorted([ng, good_01, good_03]), rtol=1e-6)
    assert metric.compute()["O-AUROC"] == 0.0  # the defective object has the lowest geometric mean


def test_view_scores_fuse_over_illuminations():
    metric = ViewAUROC(bootstrap_samples=0)
    metric.update(hand_batch())
    views = metric.arrays().views
    # by hand: 0.2, 0.4 | 0.6 (defect), 0.1 | 0.5, 0.2 — the defective view tops every normal one
    expected_views = [(0.1, 0), (0.2, 0), (0.2, 0), (0.4, 0), (0.5, 0), (0.6, 1)]
    assert sorted(zip(views.score.round(12), views.label)) == expected_views
    assert metric.compute() == {"I-AUROC": 1.0}
    # without fusion the per-image AUROC is lower (the 0.3 image of the defective view ties and loses):
    per_image = ScoreMetric("image", "auroc")
    per_image.update(hand_batch())
    batch = hand_batch()
    expected = roc_auc_score(batch["label"].numpy(), batch["pred_score"].numpy())
    assert per_image.compute()["image-AUROC"] == pytest.approx(expected, abs=1e-12)
    assert expected == pytest.approx(38.5 / 45, abs=1e-6)  # (15 + 15 + 8.5) pairs won of 3 * 15


def test_view_maps_mean_and_masks_max():
    batch = hand_batch()
    batch["mask"][1] = 0.0  # the mask of NG_02/A000 exists under I01 and I03 only
    suite = m2ad_suite(EvaluationSettings(bootstrap_samples=0, per_image=False))
    suite.update(batch)
    arrays = suite.arrays()
    views = arrays.views
    # maps are stored as float16, so compare to 3 decimals
    value_at_pixel = {round(float(m[1, 1]), 3): bool(k[1, 1]) for m, k in zip(views.maps, views.masks)}
    assert value_at_pixel[0.6] is True  # mean of 0.9, 0.6, 0.3 at the defect pixel; mask = max over I01..I03
    assert value_at_pixel[0.2] is False
    assert views.maps.dtype == np.float32 and views.maps.shape == (6, 4, 4)
    result = suite.compute_from(arrays)
    assert result["P-AUROC"] == 1.0  # the fused defect pixel (0.6) tops every other fused pixel


def test_object_with_mixed_object_labels_is_an_error():
    batch = hand_batch()
    batch["object_label"][0] = 1  # one image of Good_01 claims a defective object
    metric = ObjectAUROC(bootstrap_samples=0)
    metric.update(batch)
    with pytest.raises(MetricInputError, match="object labels differ"):
        metric.compute()


def test_geometric_mean_needs_positive_scores():
    batch = hand_batch()
    batch["pred_score"][0] = 0.0
    metric = ObjectAUROC(bootstrap_samples=0, object_reduction="geometric")
    metric.update(batch)
    with pytest.raises(MetricInputError, match="positive scores"):
        metric.compute()
