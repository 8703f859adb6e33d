"""Exact threshold counts: the one primitive behind AUROC, AP, max-F1 and AUPRO.

Every ranking metric here is a function of, for each distinct value ``t`` taken by a positive
sample (descending): the positive weight with score >= t, and the number of negatives with
score >= t and > t. Thresholds where only negatives change can be skipped without changing any
of these metrics (between two positive values the TPR/PRO is constant, so the curve is a
straight horizontal segment), which is what makes the computation cheap when positives are
rare — e.g. the 1–2 % defective pixels of an AUPRO evaluation.

Two exact back ends:

- 16-bit floats (the float16 maps the evaluator stores): a histogram over the 65,536 bit
  patterns, O(n), no sort at all.
- anything else: one plain value sort (no argsort) of the samples at or above ``min_threshold``;
  positives are few and are argsorted alone.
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


def order_keys_16bit(values: np.ndarray) -> np.ndarray:
    """Map float16 values to uint16 keys whose integer order is the value order (-0.0 == +0.0)."""
    bits = values.view(np.uint16)
    bits = np.where(bits == 0x8000, np.uint16(0), bits)  # -0.0 and +0.0 are the same score
    negative = (bits & 0x8000) != 0
    return np.where(negative, ~bits, bits | np.uint16(0x8000)).astype(np.uint16, copy=False)


def _keys_to_float16(keys: np.ndarray) -> np.ndarray:
    keys = keys.astype(np.uint16)
    positive = (keys & 0x8000) != 0
    bits = np.where(positive, keys & np.uint16(0x7FFF), ~keys).astype(np.uint16)
    return bits.view(np.float16)


def threshold_counts(
    scores: np.ndarray,
    positive: np.ndarray,
    weights: np.ndarray | None = None,
    min_threshold: float = -np.inf,
) -> ThresholdCounts:
    """Exact counts at every distinct positive score (see module docstring).

    ``scores`` and ``positive`` are flattened and must have equal size; ``weights`` (optional)
    holds one non-negative weight per positive, in the order of ``scores[positive]``. With
    ``min_threshold`` the sort back end may omit thresholds below it (their counts are not
    needed by the caller); the histogram back end always returns all of them.
    """
    scores = np.asarray(scores).reshape(-1)
    positive = np.asarray(positive, dtype=bool).reshape(-1)
    if scores.size != positive.size:
        raise MetricInputError(f"scores ({scores.size} values) and labels ({positive.size} values) differ in size")
    pos_values = scores[positive]
    if weights is None:
        weights = np.ones(pos_values.size, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64).reshape(-1)
    if weights.size != pos_values.size:
        raise MetricInputError(f"{weights.size} weights given for {pos_values.size} positives")
    num_pos, num_neg = int(pos_values.size), int(scores.size - pos_values.size)
    if scores.dtype == np.float16:
        return _histogram_counts(scores, positive, pos_values, weights, num_pos, num_neg)
    return _sorted_counts(scores, pos_values, weights, num_pos, num_neg, min_threshold)


def _histogram_counts(scores, positive, pos_values, weights, num_pos, num_neg) -> ThresholdCounts:
    size = 1 << 16
    all_hist = np.bincount(order_keys_16bit(scores), minlength=size)
    pos_keys = order_keys_16bit(pos_values)
    pos_hist = np.bincount(pos_keys, minlength=size)
    pos_weight_hist = np.bincount(pos_keys, weights=weights, minlength=size)
    neg_hist = all_hist - pos_hist
    present = np.flatnonzero(pos_hist)[::-1]  # keys of positive values, descending
    neg_ge_all = np.cumsum(neg_hist[::-1])[::-1]
    return ThresholdCounts(
        thresholds=_keys_to_float16(present),
        pos_ge=np.cumsum(pos_hist[present]).astype(np.int64),
        pos_weight_ge=np.cumsum(pos_weight_hist[present]),
        neg_ge=neg_ge_all[present].astype(np.int64),
        neg_gt=(neg_ge_all[present] - neg_hist[present]).astype(np.int64),
        num_pos=num_pos,
        num_neg=num_neg,
        pos_weight_total=float(weights.sum()),
    )


def _sorted_counts(scores, pos_values, weights, num_pos, num_neg, min_threshold) -> ThresholdCounts:
    order = np.argsort(pos_values, kind="stable")
    pos_sorted, weight_sorted = pos_values[order], weights[order]
    # distinct positive values, ascending, with the positive count/weight at or above each
    first = np.flatnonzero(np.r_[True, pos_sorted[1:] != pos_sorted[:-1]]) if num_pos else np.empty(0, np.int64)
    distinct = pos_sorted[first]
    weight_above = np.r_[0.0, np.cumsum(weight_sorted)]
    pos_weight_ge = weight_above[-1] - weight_above[first]
    pos_ge = num_pos - first
    pos_gt = num_pos - np.searchsorted(pos_sorted, distinct, side="right")
    keep = distinct >= min_threshold
    distinct, pos_ge, pos_gt, pos_weight_ge = distinct[keep], pos_ge[keep], pos_gt[keep], pos_weight_ge[keep]
    selected = scores if not np.isfinite(min_threshold) else scores[scores >= min_threshold]
    all_sorted = np.sort(selected)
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


def negative_quantile_bound(scores: np.ndarray, positive: np.ndarray, fraction: float, sample: int = 1 << 20) -> float:
    """A score ``t`` with at least ``fraction`` of the negatives at or above it (exactly checked).

    Estimated from a strided sample with a safety margin, then verified by counting; falls back
    to ``-inf`` (no cut) when the check fails. Used to sort only the top of the score range
    when a curve is integrated up to a false-positive-rate limit.
    """
    scores = np.asarray(scores).reshape(-1)
    positive = np.asarray(positive, dtype=bool).reshape(-1)
    num_neg = scores.size - int(np.count_nonzero(positive))
    if fraction >= 1.0 or num_neg == 0 or scores.size < 4 * sample:
        return -np.inf
    stride = scores.size // sample
    level = max(0.0, 1.0 - min(1.0, 1.2 * fraction + 0.02))
    guess = float(np.quantile(scores[::stride], level))
    needed = int(np.ceil(fraction * num_neg))
    negatives_above = int(np.count_nonzero(scores >= guess)) - int(np.count_nonzero(scores[positive] >= guess))
    return guess if negatives_above >= needed else -np.inf
