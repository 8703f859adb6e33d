"""Binary ranking metrics on raw scores: ROC-AUC, average precision, max-F1.

Raw scores go in unchanged — no sigmoid, no rescaling (an anomaly score is any real number).
All three are exact, tie-aware functions of :func:`pico_lab.metrics.curves.threshold_counts`:

- AUROC = P(s+ > s-) + 0.5 P(s+ = s-) (Mann–Whitney form of the trapezoidal ROC area; equals
  ``sklearn.metrics.roc_auc_score``).
- AP = sum_k (R_k - R_{k-1}) P_k over thresholds descending (step-wise, no interpolation; equals
  ``sklearn.metrics.average_precision_score``).
- max-F1 = max over thresholds of 2 TP / (TP + FP + P).

Each returns ``None`` with an :class:`~pico_lab.metrics.errors.UndefinedMetricWarning` when only one
label value is present.
"""

from __future__ import annotations

import numpy as np

from pico_lab.metrics.curves import ThresholdCounts, threshold_counts
from pico_lab.metrics.errors import MetricInputError, check_binary, check_finite, warn_undefined


def ranking_counts(scores: np.ndarray, labels: np.ndarray, what: str) -> ThresholdCounts | None:
    """Validated :class:`ThresholdCounts` of raw scores vs 0/1 labels; ``None`` (warned) if one class only."""
    scores = np.asarray(scores)
    if scores.dtype.kind not in "fiub":
        raise MetricInputError(f"{what}: scores must be numeric, got dtype {scores.dtype}")
    if scores.dtype.kind != "f":
        scores = scores.astype(np.float64)
    check_finite(f"{what} scores", scores)
    positive = check_binary(f"{what} labels", labels).reshape(-1)
    if positive.size != scores.size:
        raise MetricInputError(f"{what}: {scores.size} scores but {positive.size} labels")
    num_pos = int(positive.sum())
    if num_pos == 0 or num_pos == positive.size:
        warn_undefined(what, f"only one label value among {positive.size} samples")
        return None
    return threshold_counts(scores, positive)


def auroc_from_counts(counts: ThresholdCounts) -> float:
    """Exact ROC-AUC from threshold counts (integer arithmetic, one final division)."""
    neg_lt = counts.num_neg - counts.neg_ge
    neg_eq = counts.neg_ge - counts.neg_gt
    twice = int(np.dot(counts.pos_at, 2 * neg_lt + neg_eq))
    return twice / (2.0 * counts.num_pos * counts.num_neg)


def average_precision_from_counts(counts: ThresholdCounts) -> float:
    """Average precision (sklearn's step-wise definition) from threshold counts."""
    tp = counts.pos_ge.astype(np.float64)
    precision = tp / (tp + counts.neg_ge)
    return float(np.dot(counts.pos_at, precision) / counts.num_pos)


def max_f1_from_counts(counts: ThresholdCounts) -> float:
    """Best F1 over all thresholds ``score >= t`` from threshold counts."""
    tp = counts.pos_ge.astype(np.float64)
    return float(np.max(2.0 * tp / (tp + counts.neg_ge + counts.num_pos)))


#: statistic name -> function of ThresholdCounts
FROM_COUNTS = {"auroc": auroc_from_counts, "ap": average_precision_from_counts, "f1max": max_f1_from_counts}


def statistic(name: str, scores: np.ndarray, labels: np.ndarray, what: str | None = None) -> float | None:
    """``auroc`` / ``ap`` / ``f1max`` of raw scores; ``None`` (with a warning) if undefined."""
    if name not in FROM_COUNTS:
        raise MetricInputError(f"unknown statistic {name!r}; expected one of {sorted(FROM_COUNTS)}")
    counts = ranking_counts(scores, labels, what or name)
    return None if counts is None else FROM_COUNTS[name](counts)


def auroc(scores: np.ndarray, labels: np.ndarray, what: str = "AUROC") -> float | None:
    """ROC-AUC of raw ``scores`` against 0/1 ``labels``; ``None`` (with a warning) if undefined."""
    return statistic("auroc", scores, labels, what)


def average_precision(scores: np.ndarray, labels: np.ndarray, what: str = "AP") -> float | None:
    """Average precision (sklearn's step-wise definition) of raw scores."""
    return statistic("ap", scores, labels, what)


def max_f1(scores: np.ndarray, labels: np.ndarray, what: str = "F1max") -> float | None:
    """Best F1 over all thresholds ``score >= t`` of raw scores."""
    return statistic("f1max", scores, labels, what)
