"""Seeded percentile-bootstrap intervals for AUROC over independent units (objects or views).

Test sets have tens of objects per class, so a class's O-AUROC moves by whole percent when one
object flips; the interval makes that visible. Resampling is stratified by label (positives and
negatives are resampled separately, each with replacement, keeping both counts), so every
replicate has an AUROC (Efron & Tibshirani, "An Introduction to the Bootstrap", 1993, ch. 13 —
percentile interval).
"""

from __future__ import annotations

import numpy as np

from pico_lab.metrics.errors import MetricInputError


def bootstrap_auroc(
    scores: np.ndarray, labels: np.ndarray, num_samples: int = 1000, confidence: float = 0.95, seed: int = 0
) -> tuple[float, float, np.ndarray] | None:
    """(low, high, replicates) of the AUROC of ``scores`` vs 0/1 ``labels``; ``None`` if one class only."""
    if num_samples < 1:
        raise MetricInputError(f"bootstrap num_samples must be >= 1, got {num_samples}")
    if not 0.0 < confidence < 1.0:
        raise MetricInputError(f"bootstrap confidence must be in (0, 1), got {confidence}")
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    labels = np.asarray(labels).reshape(-1).astype(bool)
    pos, neg = scores[labels], scores[~labels]
    if pos.size == 0 or neg.size == 0:
        return None
    rng = np.random.default_rng(seed)
    pos_draw = np.sort(pos[rng.integers(0, pos.size, size=(num_samples, pos.size))], axis=1)
    neg_draw = np.sort(neg[rng.integers(0, neg.size, size=(num_samples, neg.size))], axis=1)
    replicates = np.empty(num_samples, dtype=np.float64)
    for b in range(num_samples):  # Mann–Whitney: negatives below (+ half the ties) each positive
        below = np.searchsorted(neg_draw[b], pos_draw[b], side="left")
        tied = np.searchsorted(neg_draw[b], pos_draw[b], side="right") - below
        replicates[b] = (below.sum() + 0.5 * tied.sum()) / (pos.size * neg.size)
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(replicates, [alpha, 1.0 - alpha])
    return float(low), float(high), replicates


def percentile_interval(replicates: np.ndarray, confidence: float = 0.95) -> tuple[float, float]:
    """Percentile interval of bootstrap replicates (e.g. of a class mean)."""
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(np.asarray(replicates, dtype=np.float64), [alpha, 1.0 - alpha])
    return float(low), float(high)
