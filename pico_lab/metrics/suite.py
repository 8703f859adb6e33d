"""``MetricSuite``: several metrics over one shared store of predictions.

Every member is a :class:`~pico_lab.metrics.base.PredictionMetric`; the suite records the union of
their fields once (maps are not stored per metric) and computes each member on the same
:class:`~pico_lab.metrics.arrays.PredictionArrays`, so view fusion runs once.
:func:`m2ad_suite` builds the set the evaluator reports (docs/design.md "Evaluation").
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
from pico_lab.metrics.settings import EvaluationSettings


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
    settings: EvaluationSettings | None = None, threshold: float | None = None, map_dtype: str = "float16"
) -> MetricSuite:
    """The evaluator's metrics under ``settings`` (defaults when None): O-/I-AUROC (+ intervals), P-AUROC, AUPRO
    (exact, legacy), per-image AUROC/AP/F1max and pixel AUROC/AP/F1max without fusion, and decision metrics at
    ``threshold``."""
    s = settings or EvaluationSettings()
    boot = dict(bootstrap_samples=s.bootstrap_samples, confidence=s.confidence, seed=s.seed)
    metrics: list[PredictionMetric] = [ObjectAUROC(object_reduction=s.object_reduction, **boot), ViewAUROC(**boot)]
    if s.per_image:
        metrics += [ScoreMetric("image", name) for name in ("auroc", "ap", "f1max")]
    if s.pixel:
        metrics += [PixelMetric("auroc", fuse_views=True), AUPRO(True, s.fpr_limit, connectivity=s.connectivity)]
        if s.legacy_aupro:
            metrics.append(AUPRO(True, s.fpr_limit, legacy=True, legacy_steps=s.legacy_steps,
                                 connectivity=s.connectivity))
        if s.per_image:
            metrics += [PixelMetric(name, fuse_views=False) for name in ("auroc", "ap", "f1max")]
    if threshold is not None and math.isfinite(threshold):
        metrics.append(DecisionMetric(threshold))
    return MetricSuite(metrics, map_dtype=map_dtype, object_reduction=s.object_reduction)
