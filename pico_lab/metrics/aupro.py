"""AUPRO: area under the per-region-overlap curve up to a false-positive-rate limit.

Definition (Bergmann et al., "The MVTec Anomaly Detection Dataset", IJCV 2021, Sec. 4.2;
MVTec's official ``compute_pro``): each connected component of the ground-truth masks is one
region; at threshold t, PRO(t) = mean over all regions (of all images) of the fraction of the
region's pixels with score >= t, and FPR(t) = fraction of all defect-free pixels with
score >= t. The curve runs from (0, 0) over every distinct threshold to (1, 1); AUPRO is its
trapezoidal area up to FPR = ``fpr_limit`` (linearly interpolated there) divided by the limit,
so it lies in [0, 1]. Regions weigh equally, whatever their size.

:func:`aupro` is exact (all thresholds) and vectorised: positives (defect pixels) are few, so
only they are argsorted; negatives are only counted (see :mod:`pico_lab.metrics.curves`).

:func:`aupro_legacy` reproduces the number of the evaluation code M2AD and most of its baselines
ship (``cal_pro_score``, after cflow-ad): 200 thresholds evenly spaced by ``np.arange(min, max,
(max - min) / 200)``, binary map ``score > t``, only thresholds with FPR < limit kept, that FPR
range min–max rescaled to [0, 1], then the trapezoidal area. It uses a threshold loop with one
pass over all pixels per threshold, like the original; use it to compare with published tables.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from pico_lab.metrics.curves import threshold_counts
from pico_lab.metrics.errors import MetricInputError, check_finite, check_same_shape, warn_undefined


def region_ids(masks: np.ndarray, connectivity: int = 2) -> tuple[np.ndarray, int]:
    """Connected-component id (1..R) of every defect pixel of an (N, H, W) mask stack.

    Returns the ids in the flat (row-major) order of ``masks[masks]`` and the number R of
    regions; components never join across images. ``connectivity`` follows scikit-image:
    1 = 4-neighbourhood, 2 = 8-neighbourhood (the default of ``skimage.measure.label``, used by
    the official code, and of MVTec's evaluation). Each mask is labelled on its bounding box only.
    """
    if connectivity not in (1, 2):
        raise MetricInputError(f"connectivity must be 1 (4-neighbour) or 2 (8-neighbour), got {connectivity}")
    structure = ndimage.generate_binary_structure(2, connectivity)
    masks = np.asarray(masks, dtype=bool)
    rows, cols = masks.any(axis=2), masks.any(axis=1)
    pieces, offset = [], 0
    for i in np.flatnonzero(rows.any(axis=1)):
        r = np.flatnonzero(rows[i])
        c = np.flatnonzero(cols[i])
        crop = masks[i, r[0] : r[-1] + 1, c[0] : c[-1] + 1]
        labels, num = ndimage.label(crop, structure=structure)
        pieces.append(labels[crop] + offset)  # row-major order inside the crop = order in the image
        offset += num
    ids = np.concatenate(pieces).astype(np.int64) if pieces else np.empty(0, dtype=np.int64)
    return ids, offset


def _prepare(maps: np.ndarray, masks: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    maps = np.asarray(maps)
    masks = np.asarray(masks)
    if maps.ndim == 2:
        maps, masks = maps[None], masks[None]
    if maps.ndim == 4 and maps.shape[1] == 1:
        maps = maps[:, 0]
    if masks.ndim == 4 and masks.shape[1] == 1:
        masks = masks[:, 0]
    check_same_shape(f"{what} anomaly maps", maps, f"{what} masks", masks)
    if maps.ndim != 3:
        raise MetricInputError(f"{what}: maps must be (N, H, W) or (N, 1, H, W), got shape {maps.shape}")
    if maps.dtype.kind != "f":
        maps = maps.astype(np.float32)
    check_finite(f"{what} anomaly maps", maps)
    return maps, masks.astype(bool, copy=False)


def _area_to_limit(fpr: np.ndarray, pro: np.ndarray, limit: float) -> float:
    """Trapezoidal area of a curve with non-decreasing ``fpr`` from 0 to ``limit``."""
    k = int(np.searchsorted(fpr, limit, side="right"))  # fpr[k-1] <= limit < fpr[k]
    area = float(np.trapezoid(pro[:k], fpr[:k]))
    if k < fpr.size and fpr[k - 1] < limit:
        slope = (pro[k] - pro[k - 1]) / (fpr[k] - fpr[k - 1])
        pro_at_limit = pro[k - 1] + slope * (limit - fpr[k - 1])
        area += (limit - fpr[k - 1]) * (pro[k - 1] + pro_at_limit) / 2.0
    return area


def aupro(
    maps: np.ndarray, masks: np.ndarray, fpr_limit: float = 0.3, connectivity: int = 2, what: str = "AUPRO"
) -> float | None:
    """Exact, normalised AUPRO of (N, H, W) maps against binary masks (``None`` if undefined)."""
    if not 0.0 < fpr_limit <= 1.0:
        raise MetricInputError(f"{what}: fpr_limit must be in (0, 1], got {fpr_limit}")
    maps, masks = _prepare(maps, masks, what)
    region_of_pixel, num_regions = region_ids(masks, connectivity)
    if num_regions == 0 or masks.all():
        warn_undefined(what, "no defect region" if num_regions == 0 else "no defect-free pixel")
        return None
    area = np.bincount(region_of_pixel, minlength=num_regions + 1)
    weights = 1.0 / area[region_of_pixel]
    counts = threshold_counts(maps.reshape(-1), masks.reshape(-1), weights=weights, neg_fraction=fpr_limit)
    # Two points per distinct defect score d: arriving at d (negatives > d; PRO of the previous
    # threshold) and after d's ties (negatives >= d; PRO including d). Horizontal segments between
    # them are exact, so this curve has the same area as the one over every distinct threshold.
    pro = counts.pos_weight_ge / num_regions
    if pro.size == 0:  # every defect pixel scores below the top fpr_limit of normal pixels: PRO is 0 up to the limit
        return 0.0
    pro_before = np.r_[0.0, pro[:-1]]
    fpr_arrive = counts.neg_gt / counts.num_neg
    fpr_after = counts.neg_ge / counts.num_neg
    fpr = np.concatenate(([0.0], np.column_stack((fpr_arrive, fpr_after)).reshape(-1), [1.0]))
    pro_curve = np.concatenate(([0.0], np.column_stack((pro_before, pro)).reshape(-1), [pro[-1]]))
    value = _area_to_limit(fpr, np.clip(pro_curve, 0.0, 1.0), fpr_limit) / fpr_limit
    return float(np.clip(value, 0.0, 1.0))


def aupro_legacy(
    maps: np.ndarray,
    masks: np.ndarray,
    fpr_limit: float = 0.3,
    steps: int = 200,
    connectivity: int = 2,
    what: str = "AUPRO-legacy",
) -> float | None:
    """AUPRO as M2AD's official ``cal_pro_score`` computes it (see module docstring)."""
    maps, masks = _prepare(maps, masks, what)
    if maps.dtype == np.float16:
        maps = maps.astype(np.float32)
    region_of_pixel, num_regions = region_ids(masks, connectivity)
    if num_regions == 0 or masks.all():
        warn_undefined(what, "no defect region" if num_regions == 0 else "no defect-free pixel")
        return None
    lo, hi = maps.min(), maps.max()
    if not hi > lo:
        warn_undefined(what, "the maps are constant, so there is no threshold range")
        return None
    delta = (hi - lo) / steps
    negatives = maps[~masks]
    positive_scores = maps[masks]
    area = np.bincount(region_of_pixel, minlength=num_regions + 1)[1:]
    fprs, pros = [], []
    for threshold in np.arange(lo, hi, delta):
        fprs.append(np.count_nonzero(negatives > threshold) / negatives.size)
        hits = np.bincount(region_of_pixel[positive_scores > threshold], minlength=num_regions + 1)[1:]
        pros.append(float(np.mean(hits / area)))
    fprs_arr, pros_arr = np.asarray(fprs), np.asarray(pros)
    keep = fprs_arr < fpr_limit
    fprs_arr, pros_arr = fprs_arr[keep], pros_arr[keep]
    if fprs_arr.size < 2 or not fprs_arr.max() > fprs_arr.min():
        warn_undefined(what, f"fewer than two distinct FPR values below {fpr_limit} among {steps} thresholds")
        return None
    fprs_arr = (fprs_arr - fprs_arr.min()) / (fprs_arr.max() - fprs_arr.min())
    # thresholds ascend, so FPR descends: the official code's sklearn.metrics.auc takes the sign into account
    return float(-np.trapezoid(pros_arr, fprs_arr))
