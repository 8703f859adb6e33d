"""Anomaly-detection metrics: exact, tie-aware, raw scores in, ``None`` when undefined.

Functional core (numpy): :mod:`.ranking` (AUROC, AP, max-F1), :mod:`.aupro` (exact and legacy),
:mod:`.fusion` (object/view grouping), :mod:`.bootstrap`, :mod:`.decision`, :mod:`.closed_loop` (the active
evaluation's accuracy per step with Wilson intervals, paired exact McNemar tests). ``torchmetrics``
classes fed from named batch fields: :mod:`.image`, :mod:`.pixel`, :mod:`.suite` (built from :mod:`.settings`).
"""

from pico_lab.metrics.aupro import aupro, aupro_legacy
from pico_lab.metrics.errors import MetricInputError, UndefinedMetricWarning
from pico_lab.metrics.image import DecisionMetric, ImageAUROC, ObjectAUROC, ScoreMetric, ViewAUROC
from pico_lab.metrics.pixel import AUPRO, PixelAUROC, PixelMetric
from pico_lab.metrics.ranking import auroc, average_precision, max_f1
from pico_lab.metrics.settings import EvaluationSettings
from pico_lab.metrics.suite import MetricSuite, m2ad_suite

__all__ = [
    "AUPRO",
    "DecisionMetric",
    "EvaluationSettings",
    "ImageAUROC",
    "MetricInputError",
    "MetricSuite",
    "ObjectAUROC",
    "PixelAUROC",
    "PixelMetric",
    "ScoreMetric",
    "UndefinedMetricWarning",
    "ViewAUROC",
    "aupro",
    "aupro_legacy",
    "auroc",
    "average_precision",
    "m2ad_suite",
    "max_f1",
]
