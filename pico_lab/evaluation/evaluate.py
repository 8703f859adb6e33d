"""Per-class and class-mean metrics of a predictions directory (used by the evaluator and reports), and
per defect type where ``meta.json`` lists the NG objects' types.

For each class (``category``) the :func:`~pico_lab.metrics.suite.m2ad_suite` runs on that class's
rows; the class mean averages every defined per-class value (classes where a metric is undefined
are listed under ``undefined`` and left out of the mean, with a warning). The 95 % interval of a
class mean comes from averaging the per-class bootstrap replicates (classes resampled
independently).

Illumination shift. Where ``meta.json`` holds ``illumination_split`` (the datamodule trained under some
lights and holds others out, ``data.train_illuminations`` / ``data.heldout_illuminations``), ``metrics.json``
also holds, after the top-level keys (which stay as without a split: every test image, views fused over
every light of the test pass), this schema — frozen: later code reads the jobs written with it::

    "illumination_split": {"train": ["I01", ...], "heldout": ["I07", ...]},
    "in_distribution":    BLOCK,   # the test rows under the training lights
    "shifted":            BLOCK,   # the test rows under the held-out lights
    "per_illumination":   {"I01": BLOCK, ...},   # one per light of the test rows, sorted

    BLOCK = {"illuminations": [...], "per_class": ..., "mean": ..., "undefined": ..., "counts": ...,
             "num_images": N, "per_defect_type": ...}   # per_defect_type only where types are known

A block is what :func:`evaluate_predictions` computes on its rows alone, with the same meaning of every
key as at the top level: M2AD's view fusion (mean map and score over illuminations) runs over the
block's lights only, decision metrics use the same (validation) threshold, and each class's bootstrap
uses the same seed as at the top level, so blocks of one run resample the same objects.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import asdict, replace

import numpy as np

from pico_lab.evaluation.predictions import META, Predictions, PredictionsError
from pico_lab.metrics.bootstrap import percentile_interval
from pico_lab.metrics.errors import UndefinedMetricWarning
from pico_lab.metrics.keys import stable_key
from pico_lab.metrics.settings import EvaluationSettings
from pico_lab.metrics.suite import m2ad_suite

log = logging.getLogger(__name__)
#: The metrics reported per defect type (with the bootstrap interval where the metric has one).
DEFECT_TYPE_METRICS = ("O-AUROC", "I-AUROC", "AUPRO")
PROTOCOL = (
    "M2AD Synergy: O-AUROC on objects (mean of image scores), I-AUROC / P-AUROC / AUPRO on views fused over "
    "illuminations (mean map and score, max mask); image-/pixel- metrics without fusion"
)
#: The conditions of an illumination split: block name -> the split's list of lights it covers.
CONDITIONS = {"in_distribution": "train", "shifted": "heldout"}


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
    """The ``metrics.json`` content: per_class, mean, counts, undefined, threshold and settings, plus the
    illumination blocks where ``meta.json`` records a split (schema: the module docstring)."""
    settings = settings or EvaluationSettings()
    split = illumination_split(predictions)  # a malformed split is one line before any metric runs
    block = evaluate_rows(predictions, np.arange(len(predictions.table)), settings, threshold)
    metrics = {
        "protocol": PROTOCOL,
        **{key: block[key] for key in ("per_class", "mean", "undefined", "counts", "num_images")},
        "threshold": threshold,
        "settings": asdict(settings),
        **({"per_defect_type": block["per_defect_type"]} if "per_defect_type" in block else {}),
    }
    if split is not None:
        metrics.update(illumination_blocks(predictions, split, settings, threshold))
    return metrics


def evaluate_rows(
    predictions: Predictions,
    rows: np.ndarray,
    settings: EvaluationSettings,
    threshold: float | None = None,
    label: str = "",
) -> dict:
    """per_class, mean, undefined, counts, num_images (and per_defect_type) of the table rows ``rows``;
    ``label`` names the block in log lines."""
    prefix = f"{label}: " if label else ""
    categories = predictions.table["category"].to_numpy()[rows]
    per_class, counts, replicates = {}, {}, {}
    for category in sorted(set(categories.tolist())):
        class_rows = rows[categories == category]
        suite = m2ad_suite(replace(settings, seed=class_seed(settings.seed, category)), threshold=threshold)
        arrays = predictions.arrays(class_rows, settings.object_reduction, suite.fields)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", UndefinedMetricWarning)
            per_class[category] = suite.compute_from(arrays)
        for w in caught:
            log.warning("%sclass %s: %s", prefix, category, w.message)
        counts[category] = _counts(arrays)
        replicates[category] = suite.replicates
        del arrays  # this class's maps go before the next class's are read
    mean, undefined = mean_over_classes(per_class, replicates, settings.confidence, label)
    block = {"per_class": per_class, "mean": mean, "undefined": undefined, "counts": counts,
             "num_images": int(len(rows))}
    types = (getattr(predictions, "meta", None) or {}).get("defect_types")
    if types:  # [[class, object, type], ...] written by the evaluator where the data set records types
        block["per_defect_type"] = evaluate_defect_types(
            predictions, {(c, o): t for c, o, t in types}, settings, rows, label
        )
    return block


def illumination_split(predictions: Predictions) -> dict[str, list[str]] | None:
    """``meta.json``'s ``illumination_split`` ({"train": [...], "heldout": [...]}), checked against the test
    rows; None where there is none. A malformed split, or a light no test image has, is one line."""
    split = (getattr(predictions, "meta", None) or {}).get("illumination_split")
    if split is None:
        return None
    where = f"{predictions.directory / META}: illumination_split"
    split = check_illumination_split(split, where)
    present = set(predictions.table["illumination"].astype(str).tolist())
    absent = [light for light in split["train"] + split["heldout"] if light not in present]
    if absent:
        raise PredictionsError(f"{where} names {absent}, which no test image has; the test images are under "
                               f"{sorted(present)}")
    return split


def check_illumination_split(split: object, where: str) -> dict[str, list[str]]:
    """``split`` as {"train": [...], "heldout": [...]} (two non-empty, disjoint lists of light names), else one
    :class:`PredictionsError` line starting with ``where``."""
    lists = isinstance(split, Mapping) and set(split) == {"train", "heldout"} and all(
        isinstance(v, Sequence) and not isinstance(v, str) and v and all(isinstance(x, str) and x for x in v)
        for v in split.values()
    )
    if not lists:
        raise PredictionsError(f"{where} is {split!r}; expected {{'train': [lights], 'heldout': [lights]}}, "
                               "two non-empty lists of illumination names such as 'I01'")
    both = sorted(set(split["train"]) & set(split["heldout"]))
    if both:
        raise PredictionsError(f"{where} lists {both} both as training and as held-out lights")
    return {"train": list(split["train"]), "heldout": list(split["heldout"])}


def illumination_blocks(
    predictions: Predictions, split: dict[str, list[str]], settings: EvaluationSettings, threshold: float | None
) -> dict:
    """``illumination_split``, ``in_distribution``, ``shifted`` and ``per_illumination`` (module docstring)."""
    lights = predictions.table["illumination"].astype(str).to_numpy()
    unassigned = sorted(set(lights.tolist()) - set(split["train"]) - set(split["heldout"]))
    if unassigned:
        log.warning("test images under %s are in neither list of the illumination split: they count at the top "
                    "level and per illumination only", unassigned)

    def block(chosen: list[str], label: str) -> dict:
        rows = np.flatnonzero(np.isin(lights, chosen))
        return {"illuminations": list(chosen), **evaluate_rows(predictions, rows, settings, threshold, label)}

    result: dict = {"illumination_split": split}
    for name, part in CONDITIONS.items():
        result[name] = block(split[part], name)
    result["per_illumination"] = {light: block([light], light) for light in sorted(set(lights.tolist()))}
    return result


def mean_over_classes(
    per_class: dict[str, dict], replicates: dict[str, dict], confidence: float = 0.95, label: str = ""
) -> tuple[dict, dict]:
    """(class-mean of each metric, {metric: classes where it is undefined}); ``label`` names the block in logs."""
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
            log.warning("%s%s is undefined for class(es) %s; the mean leaves them out", f"{label}: " if label else "",
                        key, missing)
        mean[key] = float(np.mean(list(defined.values()))) if defined else None
        if any(f"{key}_ci_low" in v for v in per_class.values()):
            reps = [replicates[c][key] for c in defined if key in replicates.get(c, {})]
            if reps and len(reps) == len(defined):
                mean[f"{key}_ci_low"], mean[f"{key}_ci_high"] = percentile_interval(np.mean(reps, axis=0), confidence)
            else:
                mean[f"{key}_ci_low"] = mean[f"{key}_ci_high"] = None
    return mean, undefined


def evaluate_defect_types(
    predictions: Predictions,
    defect_types: dict[tuple[str, str], str],
    settings: EvaluationSettings | None = None,
    rows: np.ndarray | None = None,
    label: str = "",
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
    ``rows``: only these table rows (all by default), e.g. one illumination block's; ``label`` names it in logs.
    """
    settings = settings or EvaluationSettings()
    table = predictions.table
    chosen = np.zeros(len(table), dtype=bool)
    chosen[np.arange(len(table)) if rows is None else rows] = True
    prefix = f"{label}: " if label else ""
    categories = table["category"].to_numpy().astype(str)
    objects = table["object"].to_numpy().astype(str)
    anomalous = table["object_label"].to_numpy().astype(bool)
    kinds = np.array(
        [defect_types.get((c, o), "") if a else "" for c, o, a in zip(categories, objects, anomalous)], dtype=object
    )
    kinds[~chosen] = ""

    def suite(name: str, pixel: bool):
        return m2ad_suite(replace(settings, pixel=pixel, legacy_aupro=False, per_image=False,
                                  seed=class_seed(settings.seed, name)))

    def compute(rows: np.ndarray, name: str, pixel: bool = True):
        metrics = suite(name, pixel)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", UndefinedMetricWarning)
            values = metrics.compute_from(predictions.arrays(rows, settings.object_reduction, metrics.fields))
        for w in caught:
            log.warning("%s%s: %s", prefix, name, w.message)
        return values, metrics.replicates

    result: dict[str, dict] = {}
    for kind in sorted({k for k in kinds.tolist() if k}):
        of_kind = kinds == kind
        classes = sorted(set(categories[of_kind].tolist()))
        per_class, weights, replicates = {}, {}, {}
        for category in classes:
            type_rows = np.flatnonzero((of_kind | ~anomalous) & chosen & (categories == category))
            per_class[category], replicates[category] = compute(type_rows, f"defect:{kind}:{category}")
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
        good = ~anomalous & chosen & np.isin(categories, classes)
        pooled, _ = compute(np.flatnonzero(of_kind | good), f"defect:{kind}:pooled", pixel=False)
        entry["O-AUROC-pooled"] = pooled.get("O-AUROC")
        entry.update({
            "classes": classes,
            "ng_objects": int(sum(weights.values())),
            "good_objects": len({(c, o) for c, o in zip(categories[good], objects[good])}),
        })
        result[kind] = entry
    return result
