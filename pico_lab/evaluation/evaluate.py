"""Per-class and class-mean metrics of a predictions directory (used by the evaluator and reports), and
per defect type where ``meta.json`` lists the NG objects' types.

For each class (``category``) the :func:`~pico_lab.metrics.suite.m2ad_suite` runs on that class's
rows; the class mean averages every defined per-class value (classes where a metric is undefined
are listed under ``undefined`` and left out of the mean, with a warning). The 95 % interval of a
class mean comes from averaging the per-class bootstrap replicates (classes resampled
independently).
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import asdict, dataclass

import numpy as np

from pico_lab.evaluation.predictions import Predictions
from pico_lab.metrics.bootstrap import percentile_interval
from pico_lab.metrics.errors import UndefinedMetricWarning
from pico_lab.metrics.keys import stable_key
from pico_lab.metrics.suite import m2ad_suite

log = logging.getLogger(__name__)
#: The metrics reported per defect type (with the bootstrap interval where the metric has one).
DEFECT_TYPE_METRICS = ("O-AUROC", "I-AUROC", "AUPRO")
PROTOCOL = (
    "M2AD Synergy: O-AUROC on objects (mean of image scores), I-AUROC / P-AUROC / AUPRO on views fused over "
    "illuminations (mean map and score, max mask); image-/pixel- metrics without fusion"
)


@dataclass(frozen=True)
class EvaluationSettings:
    """Every choice of the evaluation protocol (defaults: DESIGN §4)."""

    pixel: bool = True
    legacy_aupro: bool = True
    per_image: bool = True
    fpr_limit: float = 0.3
    legacy_steps: int = 200
    connectivity: int = 2
    object_reduction: str = "mean"
    bootstrap_samples: int = 1000
    confidence: float = 0.95
    seed: int = 0


def class_seed(seed: int, category: str) -> int:
    """A per-class bootstrap seed that does not depend on class order."""
    return stable_key(str(seed), category) & 0x7FFF_FFFF_FFFF_FFFF


def _counts(arrays) -> dict:
    objects, views = arrays.objects, arrays.views
    return {
        "images": len(arrays),
        "anomalous_images": int(arrays.get("label", "counts").sum()),
        "objects": int(objects.label.size),
        "anomalous_objects": int(objects.label.sum()),
        "views": int(views.label.size),
        "anomalous_views": int(views.label.sum()),
    }


def evaluate_predictions(
    predictions: Predictions, settings: EvaluationSettings | None = None, threshold: float | None = None
) -> dict:
    """The ``metrics.json`` content: per_class, mean, counts, undefined, threshold and settings."""
    settings = settings or EvaluationSettings()
    categories = predictions.table["category"].to_numpy()
    per_class, counts, replicates = {}, {}, {}
    for category in sorted(set(categories.tolist())):
        rows = np.flatnonzero(categories == category)
        options = asdict(settings)
        options["seed"] = class_seed(settings.seed, category)
        suite = m2ad_suite(**options, threshold=threshold)
        arrays = predictions.arrays(rows, settings.object_reduction, suite.fields)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", UndefinedMetricWarning)
            per_class[category] = suite.compute_from(arrays)
        for w in caught:
            log.warning("class %s: %s", category, w.message)
        counts[category] = _counts(arrays)
        replicates[category] = suite.replicates
        del arrays  # this class's maps go before the next class's are read
    mean, undefined = mean_over_classes(per_class, replicates, settings.confidence)
    extra = {}
    types = (getattr(predictions, "meta", None) or {}).get("defect_types")
    if types:  # [[class, object, type], ...] written by the evaluator where the data set records types
        extra["per_defect_type"] = evaluate_defect_types(predictions, {(c, o): t for c, o, t in types}, settings)
    return {
        "protocol": PROTOCOL,
        "per_class": per_class,
        "mean": mean,
        "undefined": undefined,
        "counts": counts,
        "num_images": int(len(predictions.table)),
        "threshold": threshold,
        "settings": asdict(settings),
        **extra,
    }


def mean_over_classes(
    per_class: dict[str, dict], replicates: dict[str, dict], confidence: float = 0.95
) -> tuple[dict, dict]:
    """(class-mean of each metric, {metric: classes where it is undefined})."""
    keys = list(dict.fromkeys(k for values in per_class.values() for k in values))
    mean: dict[str, float | None] = {}
    undefined: dict[str, list[str]] = {}
    for key in keys:
        if key.endswith(("_ci_low", "_ci_high")):
            continue
        defined = {c: v[key] for c, v in per_class.items() if v.get(key) is not None}
        missing = sorted(set(per_class) - set(defined))
        if missing:
            undefined[key] = missing
            log.warning("%s is undefined for class(es) %s; the mean leaves them out", key, missing)
        mean[key] = float(np.mean(list(defined.values()))) if defined else None
        if any(f"{key}_ci_low" in v for v in per_class.values()):
            reps = [replicates[c][key] for c in defined if key in replicates.get(c, {})]
            if reps and len(reps) == len(defined):
                mean[f"{key}_ci_low"], mean[f"{key}_ci_high"] = percentile_interval(np.mean(reps, axis=0), confidence)
            else:
                mean[f"{key}_ci_low"] = mean[f"{key}_ci_high"] = None
    return mean, undefined


def evaluate_defect_types(
    predictions: Predictions, defect_types: dict[tuple[str, str], str], settings: EvaluationSettings | None = None
) -> dict[str, dict]:
    """O-AUROC / I-AUROC (with bootstrap intervals) and AUPRO for each defect type, compared within class.

    For a type and each class c it occurs in, the suite runs on the type's NG test objects of c against
    every Good test object of c (the protocol never ranks one class's scores against another's); the
    type's value is the mean over those classes weighted by the type's NG objects in each (with equal
    Good counts per class this is the class-stratified Mann-Whitney AUROC). Intervals average the
    per-class bootstrap replicates with the same weights (classes resampled independently).
    ``O-AUROC-pooled`` ranks the type's NG objects against the Good objects of all those classes at once,
    so it also measures how comparable the scores of different classes are. ``defect_types`` maps
    (class, object) of NG objects to their type (e.g. from PiCo-Sim's manifest); others are left out.
    """
    settings = settings or EvaluationSettings()
    table = predictions.table
    categories = table["category"].to_numpy().astype(str)
    objects = table["object"].to_numpy().astype(str)
    anomalous = table["object_label"].to_numpy().astype(bool)
    kinds = np.array(
        [defect_types.get((c, o), "") if a else "" for c, o, a in zip(categories, objects, anomalous)], dtype=object
    )

    def suite(label: str, pixel: bool):
        return m2ad_suite(
            pixel=pixel, legacy_aupro=False, per_image=False, fpr_limit=settings.fpr_limit,
            connectivity=settings.connectivity, object_reduction=settings.object_reduction,
            bootstrap_samples=settings.bootstrap_samples, confidence=settings.confidence,
            seed=class_seed(settings.seed, label),
        )

    def compute(rows: np.ndarray, label: str, pixel: bool = True):
        metrics = suite(label, pixel)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", UndefinedMetricWarning)
            values = metrics.compute_from(predictions.arrays(rows, settings.object_reduction, metrics.fields))
        for w in caught:
            log.warning("%s: %s", label, w.message)
        return values, metrics.replicates

    result: dict[str, dict] = {}
    for kind in sorted({k for k in kinds.tolist() if k}):
        of_kind = kinds == kind
        classes = sorted(set(categories[of_kind].tolist()))
        per_class, weights, replicates = {}, {}, {}
        for category in classes:
            rows = np.flatnonzero((of_kind | ~anomalous) & (categories == category))
            per_class[category], replicates[category] = compute(rows, f"defect:{kind}:{category}")
            weights[category] = len(set(objects[of_kind & (categories == category)].tolist()))
        entry: dict = {}
        for metric in DEFECT_TYPE_METRICS:
            defined = [c for c in classes if per_class[c].get(metric) is not None]
            if not defined:
                entry[metric] = None
                continue
            w = np.array([weights[c] for c in defined], dtype=np.float64)
            entry[metric] = float(np.average([per_class[c][metric] for c in defined], weights=w))
            if all(metric in replicates[c] for c in defined):
                stacked = np.average(np.stack([replicates[c][metric] for c in defined]), axis=0, weights=w)
                entry[f"{metric}_ci_low"], entry[f"{metric}_ci_high"] = percentile_interval(
                    stacked, settings.confidence
                )
        good = ~anomalous & np.isin(categories, classes)
        pooled, _ = compute(np.flatnonzero(of_kind | good), f"defect:{kind}:pooled", pixel=False)
        entry["O-AUROC-pooled"] = pooled.get("O-AUROC")
        entry.update({
            "classes": classes,
            "ng_objects": int(sum(weights.values())),
            "good_objects": len({(c, o) for c, o in zip(categories[good], objects[good])}),
        })
        result[kind] = entry
    return result
