"""``MetricSuite``: several metrics over one shared store of predictions.

Every member is a :class:`~pico_lab.metrics.base.PredictionMetric`; the suite records the union of
their fields once (maps are not stored per metric) and computes each member on the same
:class:`~pico_lab.metrics.arrays.PredictionArrays`, so view fusion runs once.
:func:`m2ad_suite` builds the set the evaluator reports (DESIGN §4).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from pico_lab.metrics.arrays import PredictionArrays
from pico_lab.metrics.base import PredictionMetric
from pico_lab.metrics.errors import MetricInputError
from pico_lab.metrics.image import DecisionMetric, ObjectAUROC, ScoreMetric, ViewAUROC
from pico_lab.metrics.pixel import AUPRO, PixelMetric


class MetricSuite(PredictionMetric):
    """Compute ``metrics`` (their own states stay empty) from one shared store."""

    def __init__(self, metrics: Sequence[PredictionMetric], **kwargs) -> None:
        members = list(metrics)
        if not members:
            raise MetricInputError("MetricSuite needs at least one metric")
        self.fields = self.union_fields(members)
        super().__init__(**kwargs)
        self._members = members  # plain list: members are not sub-modules, their states stay unused
        self.replicates: dict[str, np.ndarray] = {}

    @property
    def members(self) -> list[PredictionMetric]:
        return list(self._members)

    def compute_from(self, arrays: PredictionArrays) -> dict[str, float | None]:
        result: dict[str, float | None] = {}
        self.replicates = {}
        for metric in self._members:
            values = metric.compute_from(arrays)
            clash = sorted(set(values) & set(result))
            if clash:
                raise MetricInputError(f"two metrics of the suite report {clash}; give one a different name")
            result.update(values)
            self.replicates.update(getattr(metric, "replicates", {}))
        return result


def m2ad_suite(
    pixel: bool = True,
    legacy_aupro: bool = True,
    per_image: bool = True,
    fpr_limit: float = 0.3,
    legacy_steps: int = 200,
    connectivity: int = 2,
    object_reduction: str = "mean",
    bootstrap_samples: int = 1000,
    confidence: float = 0.95,
    seed: int = 0,
    threshold: float | None = None,
    map_dtype: str = "float16",
) -> MetricSuite:
    """The evaluator's metrics: O-/I-AUROC (+ intervals), P-AUROC, AUPRO (exact, legacy), per-image
    AUROC/AP/F1max and pixel AUROC/AP/F1max without fusion, and decision metrics at ``threshold``."""
    boot = dict(bootstrap_samples=bootstrap_samples, confidence=confidence, seed=seed)
    metrics: list[PredictionMetric] = [ObjectAUROC(object_reduction=object_reduction, **boot), ViewAUROC(**boot)]
    if per_image:
        metrics += [ScoreMetric("image", s) for s in ("auroc", "ap", "f1max")]
    if pixel:
        metrics += [PixelMetric("auroc", fuse_views=True), AUPRO(True, fpr_limit, connectivity=connectivity)]
        if legacy_aupro:
            metrics.append(AUPRO(True, fpr_limit, legacy=True, legacy_steps=legacy_steps, connectivity=connectivity))
        if per_image:
            metrics += [PixelMetric(s, fuse_views=False) for s in ("auroc", "ap", "f1max")]
    if threshold is not None and math.isfinite(threshold):
        metrics.append(DecisionMetric(threshold))
    return MetricSuite(metrics, map_dtype=map_dtype, object_reduction=object_reduction)
