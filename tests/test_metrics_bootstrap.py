"""Bootstrap intervals (seeded, over objects / views) and decision metrics at a fixed threshold."""

from __future__ import annotations

import numpy as np
import pytest

from pico_lab.metrics import MetricInputError, ObjectAUROC, UndefinedMetricWarning
from pico_lab.metrics.bootstrap import bootstrap_auroc
from pico_lab.metrics.decision import decision_metrics
from pico_lab.metrics.ranking import auroc


def scores_and_labels(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    labels = (np.arange(n) % 3 == 0).astype(int)
    return rng.normal(size=n) + 1.2 * labels, labels


def test_interval_is_seeded_and_brackets_the_estimate():
    scores, labels = scores_and_labels(40)
    low, high, reps = bootstrap_auroc(scores, labels, num_samples=500, seed=3)
    again = bootstrap_auroc(scores, labels, num_samples=500, seed=3)
    assert (low, high) == again[:2]
    assert bootstrap_auroc(scores, labels, num_samples=500, seed=4)[:2] != (low, high)
    assert low < auroc(scores, labels) < high
    assert reps.shape == (500,) and 0.0 <= reps.min() <= reps.max() <= 1.0


def test_replicates_are_exact_aurocs_of_resamples():
    scores, labels = scores_and_labels(12)
    _, _, reps = bootstrap_auroc(scores, labels, num_samples=5, seed=0)
    # rebuild replicate 0 with the same draws: positives first, then negatives (stratified)
    rng = np.random.default_rng(0)
    pos, neg = scores[labels == 1], scores[labels == 0]
    p = pos[rng.integers(0, pos.size, size=(5, pos.size))][0]
    n = neg[rng.integers(0, neg.size, size=(5, neg.size))][0]
    expected = auroc(np.r_[p, n], np.r_[np.ones(p.size), np.zeros(n.size)])
    assert reps[0] == pytest.approx(expected, abs=1e-12)


def test_interval_narrows_with_more_units():
    small = bootstrap_auroc(*scores_and_labels(30), num_samples=400, seed=0)
    large = bootstrap_auroc(*scores_and_labels(900), num_samples=400, seed=0)
    assert large[1] - large[0] < 0.5 * (small[1] - small[0])


def test_object_auroc_reports_interval_keys():
    scores, labels = scores_and_labels(30)
    batch = {
        "pred_score": np.repeat(scores, 4),
        "object_label": np.repeat(labels, 4),
        "object": [f"obj{i}" for i in range(30) for _ in range(4)],
        "category": ["c"] * 120,
    }
    metric = ObjectAUROC(bootstrap_samples=300, seed=1)
    metric.update(batch)
    result = metric.compute()
    assert result["O-AUROC"] == pytest.approx(auroc(scores, labels), abs=1e-12)
    assert result["O-AUROC_ci_low"] < result["O-AUROC"] < result["O-AUROC_ci_high"]
    assert metric.replicates["O-AUROC"].shape == (300,)


def test_decision_metrics_hand_case():
    scores = np.array([0.1, 0.5, 0.9, 0.95])
    labels = np.array([0, 1, 0, 1])
    # anomalous iff score > 0.5 (strict): predicted [0, 0, 1, 1] -> TP 1, TN 1, FP 1, FN 1
    assert decision_metrics(scores, labels, 0.5) == {"accuracy": 0.5, "TPR": 0.5, "TNR": 0.5}
    assert decision_metrics(scores, labels, 0.05) == {"accuracy": 0.5, "TPR": 1.0, "TNR": 0.0}


def test_decision_metrics_bad_input():
    with pytest.raises(MetricInputError, match="threshold must be finite"):
        decision_metrics(np.array([0.1]), np.array([0]), float("nan"))
    with pytest.warns(UndefinedMetricWarning, match="TPR"):
        assert decision_metrics(np.array([0.1, 0.7]), np.array([0, 0]), 0.5)["TPR"] is None
