"""Input checks shared by every metric: clear errors for bad input, warnings for undefined values.

Policy (a wrong number must never look like a result): NaN/inf scores or maps and map/mask size mismatches raise
:class:`MetricInputError` naming the field; a metric that is undefined on valid input (e.g. an
AUROC where only one label value occurs) is recorded as ``None`` with an
:class:`UndefinedMetricWarning` — never a silent 0.5.
"""

from __future__ import annotations

import warnings

import numpy as np


class MetricInputError(ValueError):
    """Metric input that cannot be scored (non-finite values, wrong shapes, missing fields)."""


class UndefinedMetricWarning(UserWarning):
    """A metric is undefined on this input and is recorded as ``None``."""


def warn_undefined(what: str, why: str) -> None:
    """Emit the warning that accompanies a ``None`` metric value."""
    warnings.warn(f"{what} is undefined ({why}); recorded as null", UndefinedMetricWarning, stacklevel=3)


def check_finite(name: str, values: np.ndarray) -> np.ndarray:
    """Raise when ``values`` holds NaN or inf, saying how many and where the first one is."""
    if values.size == 0 or values.dtype.kind not in "fc":
        return values
    if np.isfinite(values.min()) and np.isfinite(values.max()):  # NaN propagates: two reductions, no copy
        return values
    finite = np.isfinite(values)
    if not finite.all():
        bad = np.flatnonzero(~finite.ravel())
        first = np.unravel_index(bad[0], values.shape)
        raise MetricInputError(
            f"{name} holds {bad.size} non-finite value(s) (first at index {tuple(int(i) for i in first)}: "
            f"{values[first]!r}); metrics need finite scores and maps"
        )
    return values


def check_same_shape(name_a: str, a: np.ndarray, name_b: str, b: np.ndarray) -> None:
    """Raise when two arrays that must align (a map and its mask) differ in shape."""
    if tuple(a.shape) != tuple(b.shape):
        raise MetricInputError(
            f"{name_a} has shape {tuple(a.shape)} but {name_b} has shape {tuple(b.shape)}; they must be equal "
            "(maps are compared at the mask's size: resize the map in the model's scorer, not in the metric)"
        )


def check_binary(name: str, labels: np.ndarray) -> np.ndarray:
    """Labels as a boolean array; raise when values other than 0/1 occur."""
    labels = np.asarray(labels)
    if labels.dtype == bool or labels.size == 0:
        return labels
    if labels.dtype.kind in "iu":
        valid = labels.min() >= 0 and labels.max() <= 1
    else:
        valid = bool(np.all((labels == 0) | (labels == 1)))
    if not valid:
        values = np.unique(labels)[:5].tolist()
        raise MetricInputError(f"{name} must be 0/1, found values {values}")
    return labels.astype(bool)
