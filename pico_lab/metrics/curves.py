"""Exact threshold counts: the one primitive behind AUROC, AP, max-F1 and AUPRO.

Every ranking metric here is a function of, for each distinct value ``t`` taken by a positive
sample (descending): the positive weight with score >= t, and the number of negatives with
score >= t and > t. Thresholds where only negatives change can be skipped without changing any
of these metrics (between two positive values the TPR/PRO is constant, so the curve is a
straight horizontal segment), which is what makes the computation cheap when positives are
rare — e.g. the 1–2 % defective pixels of an AUPRO evaluation.

Only the positives are argsorted; all samples get one plain value sort (numpy's radix sort for
float16 is fast; for wider types only the scores above the false-positive-rate limit's cut are
sorted when the caller integrates up to such a limit).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pico_lab.metrics.errors import MetricInputError


@dataclass(frozen=True)
class ThresholdCounts:
    """Counts at each distinct positive score ``thresholds[k]`` (descending)."""

    thresholds: np.ndarray  #: distinct scores of positives, descending
    pos_ge: np.ndarray  #: number of positives with score >= threshold (int64)
    pos_weight_ge: np.ndarray  #: summed positive weight with score >= threshold (float64)
    neg_ge: np.ndarray  #: number of negatives with score >= threshold (int64)
    neg_gt: np.ndarray  #: number of negatives with score > threshold (int64)
    num_pos: int
    num_neg: int
    pos_weight_total: float

    @property
    def pos_at(self) -> np.ndarray:
        """Number of positives exactly at each threshold."""
        return np.diff(self.pos_ge, prepend=0)


def threshold_counts(
    scores: np.ndarray,
    positive: np.ndarray,
    weights: np.ndarray | None = None,
    neg_fraction: float = 1.0,
) -> ThresholdCounts:
    """Exact counts at every distinct positive score (see module docstring).

    ``scores`` and ``positive`` are flattened and must have equal size; ``weights`` (optional)
    holds one non-negative weight per positive, in the order of ``scores[positive]``. With
    ``neg_fraction`` < 1 the caller needs the curve only up to that false-positive rate: thresholds
    whose negative count exceeds it may then be omitted, but all counts returned are exact.
    """
    scores = np.asarray(scores).reshape(-1)
    positive = np.asarray(positive, dtype=bool).reshape(-1)
    if scores.size != positive.size:
        raise MetricInputError(f"scores ({scores.size} values) and labels ({positive.size} values) differ in size")
    pos_values = scores[np.flatnonzero(positive)]
    if weights is None:
        weights = np.ones(pos_values.size, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64).reshape(-1)
    if weights.size != pos_values.size:
        raise MetricInputError(f"{weights.size} weights given for {pos_values.size} positives")
    num_pos, num_neg = int(pos_values.size), int(scores.size - pos_values.size)

    order = np.argsort(pos_values, kind="stable")
    pos_sorted, weight_sorted = pos_values[order], weights[order]
    # distinct positive values, ascending, with the positive count/weight at or above each
    first = np.flatnonzero(np.r_[True, pos_sorted[1:] != pos_sorted[:-1]]) if num_pos else np.empty(0, np.int64)
    distinct = pos_sorted[first]
    weight_above = np.r_[0.0, np.cumsum(weight_sorted)]
    pos_weight_ge = weight_above[-1] - weight_above[first]
    pos_ge = num_pos - first
    pos_gt = num_pos - np.searchsorted(pos_sorted, distinct, side="right")

    cut, selected = _top_of_range(scores, pos_sorted, num_neg, neg_fraction)
    keep = distinct >= cut
    distinct, pos_ge, pos_gt, pos_weight_ge = distinct[keep], pos_ge[keep], pos_gt[keep], pos_weight_ge[keep]
    all_sorted = np.sort(selected)  # a plain value sort; argsort of all samples is never needed
    all_ge = all_sorted.size - np.searchsorted(all_sorted, distinct, side="left")
    all_gt = all_sorted.size - np.searchsorted(all_sorted, distinct, side="right")
    return ThresholdCounts(
        thresholds=distinct[::-1],
        pos_ge=pos_ge[::-1].astype(np.int64),
        pos_weight_ge=pos_weight_ge[::-1],
        neg_ge=(all_ge - pos_ge)[::-1].astype(np.int64),
        neg_gt=(all_gt - pos_gt)[::-1].astype(np.int64),
        num_pos=num_pos,
        num_neg=num_neg,
        pos_weight_total=float(weight_above[-1]),
    )


def _top_of_range(
    scores: np.ndarray, pos_sorted: np.ndarray, num_neg: int, neg_fraction: float, sample: int = 1 << 20
) -> tuple[float, np.ndarray]:
    """(cut, scores >= cut) with at least ``neg_fraction`` of the negatives at or above ``cut``.

    The cut is estimated from a strided sample with a safety margin and then verified by exact
    counting; without a worthwhile cut (small input, 16-bit values whose sort is a cheap radix
    sort, or a failed check) it is ``-inf`` and every score is kept.
    """
    if neg_fraction >= 1.0 or num_neg == 0 or scores.size < 4 * sample or scores.dtype.itemsize <= 2:
        return -np.inf, scores
    level = max(0.0, 1.0 - min(1.0, neg_fraction + 0.02))
    cut = float(np.quantile(scores[:: scores.size // sample], level))
    selected = scores[scores >= cut]
    pos_above = pos_sorted.size - int(np.searchsorted(pos_sorted, cut, side="left"))
    if selected.size - pos_above >= int(np.ceil(neg_fraction * num_neg)):
        return cut, selected
    return -np.inf, scores
