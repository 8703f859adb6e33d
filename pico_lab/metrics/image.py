"""Score-level metrics: O-AUROC (objects), I-AUROC (fused views), per-image AUROC/AP/max-F1,
and decision metrics at a validation threshold.

Names of the results follow PiCo's Table 1 / M2AD: ``O-AUROC`` (object score = mean of its image
scores), ``I-AUROC`` (view-level: scores fused over illuminations), ``image-AUROC`` (every image on
its own, for data without views); ``AP`` and ``F1max`` variants use the same prefixes.
"""

from __future__ import annotations

import math

import numpy as np

from pico_lab.metrics.arrays import PredictionArrays
from pico_lab.metrics.base import PredictionMetric
from pico_lab.metrics.bootstrap import bootstrap_auroc
from pico_lab.metrics.decision import decision_metrics
from pico_lab.metrics.errors import MetricInputError
from pico_lab.metrics.ranking import FROM_COUNTS, statistic

LEVELS = {"object": "O", "view": "I", "image": "image"}
STAT_NAMES = {"auroc": "AUROC", "ap": "AP", "f1max": "F1max"}
LEVEL_FIELDS = {
    "object": ("pred_score", "object_label", "object"),
    "view": ("pred_score", "label", "view"),
    "image": ("pred_score", "label"),
}


class ScoreMetric(PredictionMetric):
    """AUROC / AP / max-F1 of image scores at one level: ``object``, ``view`` or ``image``.

    ``bootstrap_samples`` > 0 adds a seeded percentile interval (``<name>_ci_low`` / ``_ci_high``)
    over the level's units (objects for O-AUROC, views for I-AUROC); AUROC only.
    """

    def __init__(
        self,
        level: str = "image",
        statistic: str = "auroc",
        bootstrap_samples: int = 0,
        confidence: float = 0.95,
        seed: int = 0,
        object_reduction: str = "mean",
        name: str | None = None,
        **kwargs,
    ) -> None:
        if level not in LEVELS:
            raise MetricInputError(f"level must be one of {sorted(LEVELS)}, got {level!r}")
        if statistic not in FROM_COUNTS:
            raise MetricInputError(f"statistic must be one of {sorted(FROM_COUNTS)}, got {statistic!r}")
        if bootstrap_samples and statistic != "auroc":
            raise MetricInputError("bootstrap intervals are implemented for statistic='auroc' only")
        self.fields = LEVEL_FIELDS[level]
        super().__init__(object_reduction=object_reduction, **kwargs)
        self.level, self.statistic = level, statistic
        self.bootstrap_samples, self.confidence, self.seed = int(bootstrap_samples), float(confidence), int(seed)
        self.name = name or f"{LEVELS[level]}-{STAT_NAMES[statistic]}"
        self.replicates: dict[str, np.ndarray] = {}

    def level_scores(self, arrays: PredictionArrays) -> tuple[np.ndarray, np.ndarray]:
        """(scores, labels) of the level's units."""
        if self.level == "object":
            return arrays.objects.score, arrays.objects.label
        if self.level == "view":
            arrays.get("score", self.name), arrays.get("label", self.name)  # clear error if not recorded
            return arrays.views.score, arrays.views.label
        return arrays.get("score", self.name), arrays.get("label", self.name)

    def compute_from(self, arrays: PredictionArrays) -> dict[str, float | None]:
        scores, labels = self.level_scores(arrays)
        result = {self.name: statistic(self.statistic, scores, labels, what=self.name)}
        self.replicates = {}
        if self.bootstrap_samples:
            interval = None
            if result[self.name] is not None:
                interval = bootstrap_auroc(scores, labels, self.bootstrap_samples, self.confidence, self.seed)
            low, high, reps = interval if interval else (None, None, None)
            result[f"{self.name}_ci_low"], result[f"{self.name}_ci_high"] = low, high
            if reps is not None:
                self.replicates[self.name] = reps
        return result


class ObjectAUROC(ScoreMetric):
    """O-AUROC: object score = mean (or geometric mean) of its image scores vs ``object_label``."""

    def __init__(self, bootstrap_samples: int = 1000, object_reduction: str = "mean", **kwargs) -> None:
        super().__init__(
            level="object", bootstrap_samples=bootstrap_samples, object_reduction=object_reduction, **kwargs
        )


class ViewAUROC(ScoreMetric):
    """I-AUROC: view score = mean over illuminations, view label = max image label."""

    def __init__(self, bootstrap_samples: int = 1000, **kwargs) -> None:
        super().__init__(level="view", bootstrap_samples=bootstrap_samples, **kwargs)


class ImageAUROC(ScoreMetric):
    """Per-image AUROC without fusion (for data without views/illuminations)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(level="image", **kwargs)


class DecisionMetric(PredictionMetric):
    """Accuracy, TPR and TNR of ``score > threshold`` per image (threshold fixed on validation)."""

    fields = ("pred_score", "label")

    def __init__(self, threshold: float, prefix: str = "", **kwargs) -> None:
        super().__init__(**kwargs)
        if not math.isfinite(float(threshold)):
            raise MetricInputError(f"DecisionMetric threshold must be finite, got {threshold}")
        self.threshold, self.prefix = float(threshold), prefix

    def compute_from(self, arrays: PredictionArrays) -> dict[str, float | None]:
        values = decision_metrics(arrays.get("score", "decision"), arrays.get("label", "decision"), self.threshold)
        return {f"{self.prefix}{k}": v for k, v in values.items()}
