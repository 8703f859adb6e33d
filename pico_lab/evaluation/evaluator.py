"""The evaluator: a Lightning callback that gathers test predictions and writes metrics.

It reads the fields ``pred_score``, ``anomaly_map``, ``label``, ``object_label``, ``mask`` and the
string fields of each test batch, keeps them on the CPU, and at the end of testing writes
``metrics.json`` into the run directory. Raw scores go in unchanged (no sigmoid anywhere).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import lightning as L
import numpy as np
import torch
from sklearn.metrics import roc_auc_score

log = logging.getLogger(__name__)


def _auroc_or_none(labels: np.ndarray, scores: np.ndarray, what: str) -> float | None:
    if len(np.unique(labels)) < 2:
        log.warning("%s: only one label value present; AUROC undefined, recorded as null", what)
        return None
    return float(roc_auc_score(labels, scores))


def compute_metrics(predictions: dict[str, list]) -> dict:
    """Per-class and mean image-level and object-level AUROC of gathered predictions."""
    categories = np.asarray(predictions["category"])
    scores = np.asarray(predictions["pred_score"], dtype=np.float64)
    labels = np.asarray(predictions["label"])
    object_labels = np.asarray(predictions["object_label"])
    objects = np.asarray(predictions["object"])
    per_class: dict[str, dict] = {}
    for category in sorted(set(categories.tolist())):
        sel = categories == category
        obj_names = sorted(set(objects[sel].tolist()))
        obj_scores = np.array([scores[sel & (objects == o)].mean() for o in obj_names])
        obj_labels = np.array([object_labels[sel & (objects == o)].max() for o in obj_names])
        per_class[category] = {
            "O-AUROC": _auroc_or_none(obj_labels, obj_scores, f"{category} O-AUROC"),
            "image-AUROC": _auroc_or_none(labels[sel], scores[sel], f"{category} image-AUROC"),
        }
    mean = {}
    for key in ("O-AUROC", "image-AUROC"):
        values = [m[key] for m in per_class.values() if m[key] is not None]
        mean[key] = float(np.mean(values)) if values else None
    return {"per_class": per_class, "mean": mean, "num_images": int(len(scores))}


class Evaluator(L.Callback):
    """Accumulate test outputs on CPU; compute and write ``metrics.json`` in ``output_dir``."""

    def __init__(self, output_dir: str) -> None:
        self.output_dir = Path(output_dir)
        self.predictions: dict[str, list] = {}
        self.metrics: dict = {}

    def on_test_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.predictions = {}

    def on_test_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
        for key in ("pred_score", "uncertainty", "label", "object_label"):
            self.predictions.setdefault(key, []).extend(torch.as_tensor(outputs[key]).cpu().tolist())
        for key in ("category", "object", "view", "illumination", "path"):
            self.predictions.setdefault(key, []).extend(outputs.get(key, [""] * len(outputs["pred_score"])))

    def on_test_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.metrics = compute_metrics(self.predictions)
        self.output_dir.mkdir(parents=True, exist_ok=True)
        (self.output_dir / "metrics.json").write_text(json.dumps(self.metrics, indent=2))
        for key, value in self.metrics["mean"].items():
            if value is not None:
                pl_module.log(f"test/{key}", value)
