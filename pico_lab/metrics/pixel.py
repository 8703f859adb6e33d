"""Pixel-level metrics: P-AUROC / AP / max-F1 and AUPRO (exact or legacy), fused or per image.

With ``fuse_views=True`` (M2AD protocol) maps are first averaged over the illuminations of each
(object, view) and masks max-pooled; names are ``P-AUROC``, ``AUPRO``, ``AUPRO-legacy``. Without
fusion every image counts on its own: ``pixel-AUROC``, ``pixel-AUPRO``, ...
"""

from __future__ import annotations

import numpy as np

from pico_lab.metrics.arrays import PredictionArrays
from pico_lab.metrics.aupro import aupro, aupro_legacy
from pico_lab.metrics.base import PredictionMetric
from pico_lab.metrics.errors import MetricInputError
from pico_lab.metrics.image import STAT_NAMES
from pico_lab.metrics.ranking import FROM_COUNTS, ranking_counts


def _maps_and_masks(arrays: PredictionArrays, fuse_views: bool, reader: str) -> tuple[np.ndarray, np.ndarray]:
    if fuse_views:
        views = arrays.views
        if views.maps is None:
            raise MetricInputError(f"{reader} needs anomaly_map and mask, which were not recorded")
        return views.maps, views.masks
    return np.asarray(arrays.get("anomaly_map", reader)), np.asarray(arrays.get("mask", reader)).astype(bool)


class PixelMetric(PredictionMetric):
    """AUROC / AP / max-F1 over all pixels (of fused views, or of images)."""

    def __init__(self, statistic: str = "auroc", fuse_views: bool = True, name: str | None = None, **kwargs) -> None:
        if statistic not in FROM_COUNTS:
            raise MetricInputError(f"statistic must be one of {sorted(FROM_COUNTS)}, got {statistic!r}")
        self.fields = ("anomaly_map", "mask", "view") if fuse_views else ("anomaly_map", "mask")
        super().__init__(**kwargs)
        self.statistic, self.fuse_views = statistic, bool(fuse_views)
        self.name = name or f"{'P' if fuse_views else 'pixel'}-{STAT_NAMES[statistic]}"

    def compute_from(self, arrays: PredictionArrays) -> dict[str, float | None]:
        def counts():  # shared by the AUROC, AP and F1max members of a suite: one sort per level
            maps, masks = _maps_and_masks(arrays, self.fuse_views, self.name)
            level = "P-level (fused views)" if self.fuse_views else "pixel-level"
            return ranking_counts(maps.reshape(-1), masks.reshape(-1), what=level)

        shared = arrays.cached(("pixel-counts", self.fuse_views), counts)
        return {self.name: None if shared is None else FROM_COUNTS[self.statistic](shared)}


class PixelAUROC(PixelMetric):
    """P-AUROC: pixel ROC-AUC on view-fused maps (``fuse_views=False``: on every image)."""

    def __init__(self, fuse_views: bool = True, **kwargs) -> None:
        super().__init__(statistic="auroc", fuse_views=fuse_views, **kwargs)


class AUPRO(PredictionMetric):
    """Normalised AUPRO up to ``fpr_limit``; ``legacy=True`` gives the official 200-threshold number."""

    def __init__(
        self,
        fuse_views: bool = True,
        fpr_limit: float = 0.3,
        legacy: bool = False,
        legacy_steps: int = 200,
        connectivity: int = 2,
        name: str | None = None,
        **kwargs,
    ) -> None:
        self.fields = ("anomaly_map", "mask", "view") if fuse_views else ("anomaly_map", "mask")
        super().__init__(**kwargs)
        if not 0.0 < fpr_limit <= 1.0:
            raise MetricInputError(f"fpr_limit must be in (0, 1], got {fpr_limit}")
        self.fuse_views, self.fpr_limit, self.legacy = bool(fuse_views), float(fpr_limit), bool(legacy)
        self.legacy_steps, self.connectivity = int(legacy_steps), int(connectivity)
        self.name = name or f"{'' if fuse_views else 'pixel-'}AUPRO{'-legacy' if legacy else ''}"

    def compute_from(self, arrays: PredictionArrays) -> dict[str, float | None]:
        maps, masks = _maps_and_masks(arrays, self.fuse_views, self.name)
        if self.legacy:
            value = aupro_legacy(maps, masks, self.fpr_limit, self.legacy_steps, self.connectivity, what=self.name)
        else:
            value = aupro(maps, masks, self.fpr_limit, self.connectivity, what=self.name)
        return {self.name: value}
