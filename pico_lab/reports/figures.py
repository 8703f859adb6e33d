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
from sklearn.metrics import roc_auc_score, roc_curve  # noqa: E402

from pico_lab.data.errors import DataError  # noqa: E402
from pico_lab.evaluation.predictions import Predictions  # noqa: E402

log = logging.getLogger(__name__)


class FigureError(DataError):
    """A figure that cannot be drawn truthfully (its images cannot be read)."""


def _image(path: str, size: tuple[int, int]) -> np.ndarray | None:
    """The RGB image at ``path`` resized to ``size``; ``None`` for in-memory data (``scheme://`` paths).

    A file path that cannot be read is an error: a figure of blank panels would look like a result.
    """
    if not path or "://" in path:
        return None
    data = cv2.imread(path, cv2.IMREAD_COLOR)
    if data is None:
        raise FigureError(
            f"cannot read image {path} for the figure (moved, or a relative path read from another directory?)"
        )
    return cv2.cvtColor(cv2.resize(data, size[::-1], interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB)


def _code(table, i: int) -> str:
    """``obj <object> <view> <illumination>`` of row ``i``: which view and light a panel shows."""
    parts = [f"obj {table.loc[i, 'object']}"] + [str(table.loc[i, k]) for k in ("view", "illumination")
                                                  if k in table.columns]
    return " ".join(parts)


def qualitative_figure(pred: Predictions, per_class: int = 2):
    """Normal / anomalous / map over image / ground truth, ``per_class`` rows per class (a matplotlib Figure).

    Columns are titled; each row names its class, object, view and light; each image panel shows its score;
    the map panel has a colour bar (one scale for the figure) and the ground-truth outline.
    """
    table = pred.table
    rows = []
    for category in sorted(table["category"].unique()):
        sel = table[table["category"] == category]
        rows += _largest_defects(pred, sel, per_class, category)
    if not rows:
        log.warning("no class has both normal and anomalous test images: no qualitative figure")
        return None
    return _rows_figure(pred, rows)


def defect_type_figure(pred: Predictions, per_type: int = 3):
    """The qualitative layout with rows grouped by defect type (``predictions/meta.json`` ``defect_types``):
    the ``per_type`` anomalous images of each type with the largest visible defect, one per class first.
    None when the predictions carry no defect types (real M2AD)."""
    types = (getattr(pred, "meta", None) or {}).get("defect_types")
    if not types:
        return None
    of = {(c, o): t for c, o, t in types}
    table = pred.table
    kind = np.array([of.get((c, o), "") for c, o in zip(table["category"], table["object"])], dtype=object)
    rows = []
    for name in sorted({t for _, _, t in types}):
        picked = []
        for category in sorted(table.loc[kind == name, "category"].unique()):
            sel = table[(table["category"] == category) & ((kind == name) | (table["label"] == 0))]
            picked += _largest_defects(pred, sel, 1, f"{name}\n{category}")
        rows += picked[:per_type]
    return _rows_figure(pred, rows) if rows else None


def _largest_defects(pred: Predictions, sel, count: int, label: str) -> list[tuple[str, int, int]]:
    """(row label, a normal image of the same view, anomalous image) for the ``count`` largest defects of ``sel``."""
    bad = sel[sel["label"] == 1].index.to_numpy()
    good = sel[(sel["label"] == 0) & (sel["object_label"] == 0)].index.to_numpy()
    if len(bad) == 0 or len(good) == 0:
        return []
    area = pred.masks(bad).sum(axis=(1, 2))
    rows = []
    for i in bad[np.argsort(-area)][:count]:
        same_view = good[sel.loc[good, "view"].to_numpy() == sel.loc[i, "view"]]
        rows.append((label, int((same_view if len(same_view) else good)[0]), int(i)))
    return rows


def _rows_figure(pred: Predictions, rows: list[tuple[str, int, int]]):
    table = pred.table
    h, w = pred.map_shape
    shown = np.asarray(pred.maps[[r[2] for r in rows]], dtype=np.float32)
    vmin, vmax = float(shown.min()), float(np.quantile(shown, 0.999))
    fig, axes = plt.subplots(len(rows), 4, figsize=(9, 2.3 * len(rows)), squeeze=False)
    blank = np.zeros((h, w, 3), np.uint8)
    image = None
    for r, (ax_row, (category, normal, anomalous)) in enumerate(zip(axes, rows)):
        normal_img = _image(table.loc[normal, "path"], (h, w))
        bad_img = _image(table.loc[anomalous, "path"], (h, w))
        bad_img = bad_img if bad_img is not None else blank
        mask = pred.masks(np.array([anomalous]))[0]
        ax_row[0].imshow(normal_img if normal_img is not None else blank)
        ax_row[1].imshow(bad_img)
        ax_row[2].imshow(bad_img)
        image = ax_row[2].imshow(np.asarray(pred.maps[anomalous], dtype=np.float32), cmap="jet", alpha=0.5,
                                 vmin=vmin, vmax=vmax)
        ax_row[2].contour(mask, levels=[0.5], colors="white", linewidths=0.8)
        ax_row[3].imshow(bad_img)
        ax_row[3].contour(mask, levels=[0.5], colors="red", linewidths=1)
        ax_row[0].set_xlabel(f"{_code(table, normal)}\nscore {table.loc[normal, 'pred_score']:.3g}", fontsize=7)
        ax_row[1].set_xlabel(f"{_code(table, anomalous)}\nscore {table.loc[anomalous, 'pred_score']:.3g}",
                             fontsize=7)
        ax_row[0].set_ylabel(category, fontsize=9)
        for ax, title in zip(ax_row, ("normal", "anomalous", "predicted map (outline: truth)", "ground truth")):
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:  # (``ax_row is axes[0]`` is never true: numpy indexing makes a new view)
                ax.set_title(title, fontsize=9)
    fig.tight_layout()
    bar = fig.colorbar(image, ax=axes[:, 2].tolist(), fraction=0.046, pad=0.02)
    bar.set_label("anomaly score (map)", fontsize=7)
    bar.ax.tick_params(labelsize=6)
    return fig


def _grouped(table, keys: list[str]):
    grouped = table.groupby(keys, sort=True)
    return grouped["pred_score"].mean().to_numpy(), grouped["label"].max().to_numpy()


def roc_figure(pred: Predictions):
    """Per-class ROC curves, objects (mean image score vs object label) and views (fused over illuminations);
    each legend entry carries the class's AUC."""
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
                ax.plot(fpr, tpr, label=f"{category} (AUC {100 * roc_auc_score(labels, scores):.1f})", linewidth=1)
    for ax, title in zip(axes, ("object level (O-AUROC)", "view level (I-AUROC)")):
        ax.plot([0, 1], [0, 1], "k:", linewidth=0.8)
        ax.set(
            title=title,
            xlabel="false positive rate",
            ylabel="true positive rate",
            xlim=(-0.02, 1.02),
            ylim=(-0.02, 1.02),
        )
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    return fig


def run_figures(pred: Predictions) -> dict[str, object]:
    """The run's figures by file name, drawn in memory (nothing is written if one cannot be drawn)."""
    figures = {
        "qualitative.png": qualitative_figure(pred),
        "defect_types.png": defect_type_figure(pred),
        "roc.png": roc_figure(pred),
    }
    return {name: fig for name, fig in figures.items() if fig is not None}


def save_figures(figures: dict[str, object], directory: Path) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, fig in figures.items():
        fig.savefig(directory / name, dpi=110)
        plt.close(fig)
        paths.append(directory / name)
    return paths


def write_run_figures(pred: Predictions, directory: Path) -> list[Path]:
    return save_figures(run_figures(pred), directory)


def log_figures(trainer, paths: list[Path]) -> None:
    """Send figures to the run's loggers that take images (wandb); CSV logging keeps the files only."""
    for logger in getattr(trainer, "loggers", []):
        if hasattr(logger, "log_image"):
            logger.log_image(key="figures", images=[str(p) for p in paths], caption=[p.stem for p in paths])
