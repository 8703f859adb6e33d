"""AUROC / AP / max-F1 against sklearn on random and tied raw scores; undefined and bad input."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.metrics import average_precision_score, precision_recall_curve, roc_auc_score

from pico_lab.metrics import MetricInputError, UndefinedMetricWarning, auroc, average_precision, max_f1


def sklearn_max_f1(labels: np.ndarray, scores: np.ndarray) -> float:
    precision, recall, _ = precision_recall_curve(labels, scores)
    with np.errstate(invalid="ignore", divide="ignore"):
        f1 = np.where(precision + recall > 0, 2 * precision * recall / (precision + recall), 0.0)
    return float(f1.max())


@pytest.mark.parametrize("dtype", [np.float64, np.float32, np.float16])
@pytest.mark.parametrize("ties", [False, True])
def test_matches_sklearn_on_random_and_tied_scores(dtype, ties):
    rng = np.random.default_rng(7)
    for _ in range(20):
        n = int(rng.integers(5, 400))
        labels = rng.integers(0, 2, n)
        labels[:2] = [0, 1]
        scores = rng.integers(0, 6, n) if ties else rng.normal(size=n) * 10 ** rng.uniform(-3, 3)
        scores = scores.astype(dtype)
        reference = scores.astype(np.float64)  # the same values sklearn sees
        assert auroc(scores, labels) == pytest.approx(roc_auc_score(labels, reference), abs=1e-6)
        assert average_precision(scores, labels) == pytest.approx(average_precision_score(labels, reference), abs=1e-6)
        assert max_f1(scores, labels) == pytest.approx(sklearn_max_f1(labels, reference), abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(-3, 3), st.booleans()), min_size=2, max_size=60))
def test_auroc_property_heavy_ties(pairs):
    scores = np.array([p[0] for p in pairs], dtype=np.float64)
    labels = np.array([p[1] for p in pairs], dtype=int)
    if labels.min() == labels.max():
        with pytest.warns(UndefinedMetricWarning):
            assert auroc(scores, labels) is None
        return
    assert auroc(scores, labels) == pytest.approx(roc_auc_score(labels, scores), abs=1e-9)
    assert average_precision(scores, labels) == pytest.approx(average_precision_score(labels, scores), abs=1e-9)


def test_raw_scores_are_never_squashed():
    # Logit-like raw scores far in the tail: a sigmoid in float32 maps all of them to 1.0 (AUROC 0.5).
    scores = np.array([30.0, 31.0, 32.0, 33.0, 40.0, 41.0], dtype=np.float32)
    labels = np.array([0, 0, 0, 1, 1, 1])
    assert 1.0 / (1.0 + np.exp(-scores)).astype(np.float32).min() == 1.0  # what a sigmoid would do
    assert auroc(scores, labels) == 1.0
    assert auroc(-scores, labels) == 0.0
    # any strictly increasing transform leaves the value unchanged
    assert auroc(np.exp(scores.astype(np.float64) / 10), labels) == auroc(scores, labels)


def test_one_label_value_is_null_with_warning_not_half():
    with pytest.warns(UndefinedMetricWarning, match="only one label value"):
        assert auroc(np.array([0.1, 0.9, 0.5]), np.array([1, 1, 1])) is None
    with pytest.warns(UndefinedMetricWarning):
        assert average_precision(np.array([0.1, 0.9]), np.array([0, 0])) is None


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_scores_raise(bad):
    with pytest.raises(MetricInputError, match="non-finite"):
        auroc(np.array([0.1, bad, 0.3]), np.array([0, 1, 1]))


def test_bad_labels_and_sizes_raise():
    with pytest.raises(MetricInputError, match="0/1"):
        auroc(np.array([0.1, 0.2]), np.array([0, 2]))
    with pytest.raises(MetricInputError, match="labels"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            auroc(np.array([0.1, 0.2, 0.3]), np.array([0, 1]))
