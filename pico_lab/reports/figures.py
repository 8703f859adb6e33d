"""Figures of a test run, drawn from its saved predictions (``predictions/``, see README).

- ``qualitative.png`` — the paper's Fig. 5 layout: per class, a normal image, an anomalous image,
  the predicted map over the anomalous image, and the ground-truth outline.
- ``roc.png`` — ROC curves of the object-level (O-AUROC) and view-level (I-AUROC) scores per class.
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from sklearn.metrics import roc_curve  # noqa: E402

from pico_lab.evaluation.predictions import Predictions  # noqa: E402

log = logging.getLogger(__name__)


def _image(path: str, size: tuple[int, int]) -> np.ndarray | None:
    data = cv2.imread(path, cv2.IMREAD_COLOR) if path and "://" not in path else None
    if data is None:
        return None
    return cv2.cvtColor(cv2.resize(data, size[::-1], interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB)


def qualitative_grid(pred: Predictions, path: Path, per_class: int = 2) -> Path | None:
    """Normal / anomalous / map over image / ground truth, ``per_class`` rows per class."""
    table = pred.table
    rows = []
    for category in sorted(table["category"].unique()):
        sel = table[table["category"] == category]
        bad = sel[sel["label"] == 1].index.to_numpy()
        good = sel[(sel["label"] == 0) & (sel["object_label"] == 0)].index.to_numpy()
        if len(bad) == 0 or len(good) == 0:
            continue
        area = pred.masks(bad).sum(axis=(1, 2))
        for i in bad[np.argsort(-area)][:per_class]:
            same_view = good[table.loc[good, "view"].to_numpy() == table.loc[i, "view"]]
            rows.append((category, int((same_view if len(same_view) else good)[0]), int(i)))
    if not rows:
        log.warning("no class has both normal and anomalous test images: no qualitative figure")
        return None
    h, w = pred.map_shape
    vmax = float(np.quantile(np.asarray(pred.maps[[r[2] for r in rows]], dtype=np.float32), 0.999))
    fig, axes = plt.subplots(len(rows), 4, figsize=(8, 2.1 * len(rows)), squeeze=False)
    for ax_row, (category, normal, anomalous) in zip(axes, rows):
        normal_img = _image(table.loc[normal, "path"], (h, w))
        bad_img = _image(table.loc[anomalous, "path"], (h, w))
        anomaly_map = np.asarray(pred.maps[anomalous], dtype=np.float32)
        mask = pred.masks(np.array([anomalous]))[0]
        blank = np.zeros((h, w, 3), np.uint8)
        ax_row[0].imshow(normal_img if normal_img is not None else blank)
        ax_row[1].imshow(bad_img if bad_img is not None else blank)
        ax_row[2].imshow(bad_img if bad_img is not None else blank)
        ax_row[2].imshow(anomaly_map, cmap="jet", alpha=0.5, vmin=float(anomaly_map.min()), vmax=vmax)
        ax_row[3].imshow(bad_img if bad_img is not None else blank)
        ax_row[3].contour(mask, levels=[0.5], colors="red", linewidths=1)
        ax_row[0].set_ylabel(category, fontsize=8)
        for ax, title in zip(ax_row, ("normal", "anomalous", "predicted map", "ground truth")):
            ax.set_xticks([])
            ax.set_yticks([])
            if ax_row is axes[0]:
                ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _grouped(table, keys: list[str]):
    grouped = table.groupby(keys, sort=True)
    return grouped["pred_score"].mean().to_numpy(), grouped["label"].max().to_numpy()


def roc_figure(pred: Predictions, path: Path) -> Path:
    """Per-class ROC curves: objects (mean image score vs object label), views (fused over illuminations)."""
    table = pred.table
    fig, axes = plt.subplots(1, 2, figsize=(9, 4))
    for category in sorted(table["category"].unique()):
        sel = table[table["category"] == category]
        objects = sel.groupby("object", sort=True)
        levels = (
            (objects["pred_score"].mean().to_numpy(), objects["object_label"].max().to_numpy()),
            _grouped(sel, ["object", "view"]),
        )
        for ax, (scores, labels) in zip(axes, levels):
            if len(np.unique(labels)) == 2:
                fpr, tpr, _ = roc_curve(labels, scores)
                ax.plot(fpr, tpr, label=category, linewidth=1)
    for ax, title in zip(axes, ("object level (O-AUROC)", "view level (I-AUROC)")):
        ax.plot([0, 1], [0, 1], "k:", linewidth=0.8)
        ax.set(
            title=title,
            xlabel="false positive rate",
            ylabel="true positive rate",
            xlim=(-0.02, 1.02),
            ylim=(-0.02, 1.02),
        )
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_run_figures(pred: Predictions, directory: Path) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    paths = [qualitative_grid(pred, directory / "qualitative.png"), roc_figure(pred, directory / "roc.png")]
    return [p for p in paths if p is not None]


def log_figures(trainer, paths: list[Path]) -> None:
    """Send figures to the run's loggers that take images (wandb); CSV logging keeps the files only."""
    for logger in getattr(trainer, "loggers", []):
        if hasattr(logger, "log_image"):
            logger.log_image(key="figures", images=[str(p) for p in paths], caption=[p.stem for p in paths])
