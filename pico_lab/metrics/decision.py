"""Decision metrics at a fixed threshold: accuracy, TPR, TNR (active evaluation, paper §4.4).

The threshold comes from the validation split (``AnomalyModule.image_threshold``, a quantile of
normal validation scores) and is never fitted on test data. A sample is called anomalous when
its raw score is strictly above the threshold.
"""

from __future__ import annotations

import math

import numpy as np

from pico_lab.metrics.errors import MetricInputError, check_binary, check_finite, warn_undefined


def decision_metrics(scores: np.ndarray, labels: np.ndarray, threshold: float, what: str = "decision") -> dict:
    """``accuracy``, ``TPR`` (recall of anomalies), ``TNR`` (specificity) of ``score > threshold``."""
    if not math.isfinite(threshold):
        raise MetricInputError(f"{what}: threshold must be finite, got {threshold} (was it fixed on validation?)")
    scores = check_finite(f"{what} scores", np.asarray(scores, dtype=np.float64).reshape(-1))
    labels = check_binary(f"{what} labels", labels).reshape(-1)
    if scores.size != labels.size or scores.size == 0:
        raise MetricInputError(f"{what}: {scores.size} scores but {labels.size} labels")
    predicted = scores > threshold
    num_pos, num_neg = int(labels.sum()), int((~labels).sum())
    tp, tn = int((predicted & labels).sum()), int((~predicted & ~labels).sum())
    if num_pos == 0:
        warn_undefined(f"{what} TPR", "no anomalous sample")
    if num_neg == 0:
        warn_undefined(f"{what} TNR", "no normal sample")
    return {
        "accuracy": (tp + tn) / labels.size,
        "TPR": tp / num_pos if num_pos else None,
        "TNR": tn / num_neg if num_neg else None,
    }
