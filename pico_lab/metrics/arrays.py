"""The accumulated predictions a metric computes from, with cached object/view fusion.

One :class:`PredictionArrays` holds numpy arrays (or read-only memmaps) of the per-image fields
metrics read; fusion (:mod:`pico_lab.metrics.fusion`) is computed once and shared by every metric
of a :class:`~pico_lab.metrics.suite.MetricSuite`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from pico_lab.metrics.errors import MetricInputError
from pico_lab.metrics.fusion import Groups, group_label, group_maps, group_mean

#: Per-image arrays: name -> what it holds.
ARRAY_FIELDS = {
    "score": "(N,) float64 raw image anomaly score (pred_score)",
    "label": "(N,) int64 image label, 1 = anomalous view/image",
    "object_label": "(N,) int64 object label, 1 = defective object",
    "object_key": "(N,) int64 stable key of (category, object)",
    "view_key": "(N,) int64 stable key of (category, object, view)",
    "anomaly_map": "(N, H, W) float16/float32 anomaly map",
    "mask": "(N, H, W) bool/uint8 ground-truth mask",
}


@dataclass(frozen=True)
class FusedViews:
    """View-level predictions: one row per (object, view), fused over illuminations (``None``: not recorded)."""

    score: np.ndarray | None
    label: np.ndarray | None
    maps: np.ndarray | None
    masks: np.ndarray | None


@dataclass(frozen=True)
class FusedObjects:
    """Object-level predictions: one row per object."""

    score: np.ndarray
    label: np.ndarray


class PredictionArrays:
    """Per-image fields (see :data:`ARRAY_FIELDS`); missing ones are ``None``."""

    def __init__(self, object_reduction: str = "mean", **arrays: np.ndarray | None) -> None:
        unknown = sorted(set(arrays) - set(ARRAY_FIELDS))
        if unknown:
            raise MetricInputError(f"unknown prediction arrays {unknown}; known: {sorted(ARRAY_FIELDS)}")
        self._arrays = {k: v for k, v in arrays.items() if v is not None}
        sizes = {k: len(v) for k, v in self._arrays.items()}
        if len(set(sizes.values())) > 1:
            raise MetricInputError(f"prediction arrays differ in length: {sizes}")
        self.object_reduction = object_reduction
        self._cache: dict = {}

    def __len__(self) -> int:
        return next((len(v) for v in self._arrays.values()), 0)

    def has(self, name: str) -> bool:
        return name in self._arrays

    def get(self, name: str, reader: str) -> np.ndarray:
        """The array ``name``; the error names the metric that needed it."""
        if name not in self._arrays:
            raise MetricInputError(f"{reader} needs the field {name!r} ({ARRAY_FIELDS[name]}), which was not recorded")
        return self._arrays[name]

    def cached(self, key: object, make: Callable[[], Any]) -> Any:
        """``make()`` once per key (intermediate results shared by the metrics of a suite)."""
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]

    @cached_property
    def objects(self) -> FusedObjects:
        groups = Groups.of(self.get("object_key", "object fusion"))
        score = group_mean(self.get("score", "object fusion"), groups, self.object_reduction, "object scores")
        label = group_label(self.get("object_label", "object fusion"), groups, consistent=True, what="object labels")
        return FusedObjects(score, label)

    @cached_property
    def views(self) -> FusedViews:
        groups = Groups.of(self.get("view_key", "view fusion"))
        score = group_mean(self._arrays["score"], groups) if self.has("score") else None
        label = group_label(self._arrays["label"], groups) if self.has("label") else None
        maps = masks = None
        if self.has("anomaly_map") and self.has("mask"):
            maps, masks = group_maps(self._arrays["anomaly_map"], self._arrays["mask"], groups)
        return FusedViews(score, label, maps, masks)
