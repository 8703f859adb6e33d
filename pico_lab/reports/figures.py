"""Figures of a test run, drawn from its saved predictions (``predictions/``, see README).

- ``qualitative.png`` — the paper's Fig. 5 layout: per class, a normal image, an anomalous image,
  the predicted map over the anomalous image, and the ground-truth outline. The normal image is the same
  view under the same light as the anomalous one (the paper's comparison: only the defect differs).
- ``defect_types.png`` — the same layout, rows grouped by defect type (simulated data).
- ``roc.png`` — ROC curves of the object-level (O-AUROC) and view-level (I-AUROC) scores per class.

Each carries a title naming the model, the run and the image threshold; every score in a figure is printed at
one precision (:func:`score_decimals`). Files are palette PNGs of at most :data:`MAX_FIGURE_BYTES` (the resolution
drops from :data:`DPI` towards :data:`MIN_DPI` until one fits, then the palette shrinks).
"""

from __future__ import annotations

import io
import logging
import math
import re
import textwrap
from pathlib import Path

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402
from matplotlib.ticker import FormatStrFormatter  # noqa: E402
from omegaconf.errors import OmegaConfBaseException  # noqa: E402
from PIL import Image  # noqa: E402
from sklearn.metrics import roc_auc_score, roc_curve  # noqa: E402

from pico_lab.data.errors import DataError  # noqa: E402
from pico_lab.evaluation.predictions import Predictions  # noqa: E402
from pico_lab.runs import recorded_config  # noqa: E402

log = logging.getLogger(__name__)

#: The largest file a run figure is saved as (bytes): one a reviewer can paste into a page or a pull request.
MAX_FIGURE_BYTES = 300_000
#: Dots per inch a figure is first saved at, and the lowest tried before a figure is kept over the budget.
DPI = 110
MIN_DPI = 50
#: Palette sizes tried in turn at :data:`MIN_DPI` (a figure of noisy photographs that is still too large there).
FALLBACK_COLOURS = (128, 64, 32, 16)
#: Decimals of every score in a figure (more where the largest score is below 0.01: three significant digits).
SCORE_DECIMALS = 3
#: Characters per title line before it wraps (a sweep job's folder name is long).
TITLE_WIDTH = 100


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


def score_decimals(values) -> int:
    """Decimals that print every score of a figure at one precision: :data:`SCORE_DECIMALS`, more when the
    largest finite ``|value|`` is below 0.01 (then three significant digits of it)."""
    size = np.abs(np.asarray(values, dtype=np.float64).ravel())
    size = size[np.isfinite(size) & (size > 0)]
    if not size.size:
        return SCORE_DECIMALS
    return int(np.clip(2 - np.floor(np.log10(size.max())), SCORE_DECIMALS, 8))


def _threshold(pred: Predictions) -> float | None:
    """The image threshold ``meta.json`` records (fixed on validation); None when it is absent or not finite."""
    value = (getattr(pred, "meta", None) or {}).get("image_threshold")
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def model_name(run: Path) -> str | None:
    """``Model (Backbone)``: the class names of ``model._target_`` / ``model.backbone._target_`` in the run's
    recorded Hydra config (``.hydra/as_run/`` or ``.hydra/config.yaml``); None without a readable one."""
    try:
        config = recorded_config(run)
    except (OSError, ValueError, yaml.YAMLError, OmegaConfBaseException) as err:
        log.warning("%s/.hydra: config unreadable (%s); the figure title names no model", run, err)
        return None
    model = (config or {}).get("model") if isinstance(config, dict) else None
    if not isinstance(model, dict) or not model.get("_target_"):
        return None
    name = str(model["_target_"]).rsplit(".", 1)[-1]
    backbone = model.get("backbone")
    if isinstance(backbone, dict) and backbone.get("_target_"):
        name += f" ({str(backbone['_target_']).rsplit('.', 1)[-1]})"
    return name


def run_title(pred: Predictions, decimals: int = SCORE_DECIMALS) -> str:
    """``<model> — run <parent>/<run folder>`` and ``image threshold <t>``: the run is the folder holding
    ``predictions/``, the model comes from its recorded config (:func:`model_name`)."""
    run = Path(pred.directory).resolve().parent
    threshold = _threshold(pred)
    shown = f"{threshold:.{decimals}f}" if threshold is not None else "none (not fixed on validation)"
    head = f"{model_name(run) or 'model not recorded'} — run {run.parent.name}/{run.name}"
    return "\n".join([*_wrap(head, TITLE_WIDTH), f"image threshold {shown}"])


def _wrap(text: str, width: int) -> list[str]:
    """``text`` in lines of at most ``width`` characters, broken after a space or a comma (a sweep job's folder
    name is its overrides joined by commas), a piece longer than a line cut."""
    lines = [""]
    for piece in re.split(r"(?<=[,\s])", text):
        if len(lines[-1]) + len(piece) > width and lines[-1]:
            lines.append("")
        lines[-1] += piece
    return [cut for line in lines for cut in textwrap.wrap(line, width, break_on_hyphens=False)]


def qualitative_figure(pred: Predictions, per_class: int = 2, title: str | None = None):
    """Normal / anomalous / map over image / ground truth, ``per_class`` rows per class (a matplotlib Figure).

    Columns are titled; each row names its class, object, view and light; each image panel shows its score;
    the map panel has a colour bar (one scale for the figure) and the ground-truth outline. ``title``: the
    figure's title (default :func:`run_title`).
    """
    table = pred.table
    rows = []
    for category in sorted(table["category"].unique()):
        sel = table[table["category"] == category]
        rows += _largest_defects(pred, sel, per_class, category)
    if not rows:
        log.warning("no class has both normal and anomalous test images: no qualitative figure")
        return None
    return _rows_figure(pred, rows, title)


def defect_type_figure(pred: Predictions, per_type: int = 3, title: str | None = None):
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
    return _rows_figure(pred, rows, title) if rows else None


#: A row of the qualitative layout: (row label, normal row, anomalous row, note under the normal panel).
Row = tuple[str, int, int, str]


def _largest_defects(pred: Predictions, sel, count: int, label: str) -> list[Row]:
    """A row for each of the ``count`` largest defects of ``sel``, beside a normal image of the same view under
    the same light (a normal object of the class); where none exists, the same view under another light, else
    any normal image, with a note saying which (view, light) had none."""
    bad = sel[sel["label"] == 1].index.to_numpy()
    good = sel[(sel["label"] == 0) & (sel["object_label"] == 0)].index.to_numpy()
    if len(bad) == 0 or len(good) == 0:
        return []
    keys = [k for k in ("view", "illumination") if k in sel.columns]
    area = pred.masks(bad).sum(axis=(1, 2))
    rows = []
    for i in bad[np.argsort(-area, kind="stable")][:count]:
        wanted = [sel.loc[i, k] for k in keys]
        for depth in range(len(keys), -1, -1):  # (view, light), then the view alone, then any normal image
            same = np.ones(len(good), bool)
            for key, value in zip(keys[:depth], wanted):
                same &= sel.loc[good, key].to_numpy() == value
            if same.any():
                break
        note = "" if depth == len(keys) else f"(no normal at {' '.join(map(str, wanted))})"
        rows.append((label, int(good[same][0]), int(i), note))
    return rows


def _rows_figure(pred: Predictions, rows: list[Row], title: str | None = None):
    """The qualitative grid of ``rows``: one colour bar for the map column, a title, scores at one precision;
    laid out by matplotlib's constrained layout, so no label runs into a neighbouring panel."""
    table = pred.table
    h, w = pred.map_shape
    shown = np.asarray(pred.maps[[r[2] for r in rows]], dtype=np.float32)
    vmin, vmax = float(shown.min()), float(np.quantile(shown, 0.999))
    scores = table.loc[[i for r in rows for i in r[1:3]], "pred_score"].to_numpy(np.float64)
    threshold = _threshold(pred)
    decimals = score_decimals([*scores, vmin, vmax, *([threshold] if threshold is not None else [])])
    fig, axes = plt.subplots(len(rows), 4, figsize=(9, 2.3 * len(rows) + 0.5), squeeze=False, layout="constrained")
    blank = np.zeros((h, w, 3), np.uint8)
    image = None
    for r, (ax_row, (category, normal, anomalous, note)) in enumerate(zip(axes, rows)):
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
        caption = f"{_code(table, normal)}\nscore {table.loc[normal, 'pred_score']:.{decimals}f}"
        ax_row[0].set_xlabel(caption + (f"\n{note}" if note else ""), fontsize=7)
        ax_row[1].set_xlabel(f"{_code(table, anomalous)}\nscore {table.loc[anomalous, 'pred_score']:.{decimals}f}",
                             fontsize=7)
        ax_row[0].set_ylabel(category, fontsize=9)
        for ax, column in zip(ax_row, ("normal", "anomalous", "predicted map (outline: truth)", "ground truth")):
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:  # (``ax_row is axes[0]`` is never true: numpy indexing makes a new view)
                ax.set_title(column, fontsize=9)
    bar = fig.colorbar(image, ax=axes[:, 2].tolist(), fraction=0.046, pad=0.02)
    bar.set_label("anomaly score (map)", fontsize=7)
    bar.ax.tick_params(labelsize=6)
    bar.ax.yaxis.set_major_formatter(FormatStrFormatter(f"%.{decimals}f"))
    fig.suptitle(title if title is not None else run_title(pred, decimals), fontsize=9)
    return fig


def _grouped(table, keys: list[str]):
    grouped = table.groupby(keys, sort=True)
    return grouped["pred_score"].mean().to_numpy(), grouped["label"].max().to_numpy()


def roc_figure(pred: Predictions, title: str | None = None):
    """Per-class ROC curves, objects (mean image score vs object label) and views (fused over illuminations);
    each legend entry carries the class's AUC; ``title`` as in :func:`qualitative_figure`."""
    table = pred.table
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.4), layout="constrained")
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
    for ax, level in zip(axes, ("object level (O-AUROC)", "view level (I-AUROC)")):
        ax.plot([0, 1], [0, 1], "k:", linewidth=0.8)
        ax.set(
            title=level,
            xlabel="false positive rate",
            ylabel="true positive rate",
            xlim=(-0.02, 1.02),
            ylim=(-0.02, 1.02),
        )
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(title if title is not None else run_title(pred), fontsize=9)
    return fig


def run_figures(pred: Predictions, title: str | None = None) -> dict[str, object]:
    """The run's figures by file name, drawn in memory (nothing is written if one cannot be drawn); ``title``:
    every figure's title (default :func:`run_title`)."""
    figures = {
        "qualitative.png": qualitative_figure(pred, title=title),
        "defect_types.png": defect_type_figure(pred, title=title),
        "roc.png": roc_figure(pred, title=title),
    }
    return {name: fig for name, fig in figures.items() if fig is not None}


def _palette_png(fig, dpi: int, colours: tuple[int, ...] = (256,)) -> bytes:
    """``fig`` at ``dpi`` as a palette PNG of ``colours[0]`` colours (median cut, no dithering: flat areas stay
    flat), or of each next count in turn while the file is over :data:`MAX_FIGURE_BYTES`."""
    raw = io.BytesIO()
    fig.savefig(raw, format="png", dpi=dpi)
    picture = Image.open(raw).convert("RGB")
    for count in colours:
        out = io.BytesIO()
        picture.quantize(count, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(
            out, format="PNG", optimize=True)
        if out.tell() <= MAX_FIGURE_BYTES:
            break
    return out.getvalue()


def save_figures(figures: dict[str, object], directory: Path) -> list[Path]:
    """Write each figure as a palette PNG of at most :data:`MAX_FIGURE_BYTES`: from :data:`DPI`, the resolution
    drops by the square root of the size ratio (a PNG's size goes with its pixel count) down to :data:`MIN_DPI`,
    where the palette shrinks (:data:`FALLBACK_COLOURS`); a figure still over the budget is kept, with a warning."""
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, fig in figures.items():
        dpi = DPI
        data = _palette_png(fig, dpi)
        while len(data) > MAX_FIGURE_BYTES and dpi > MIN_DPI:
            dpi = max(MIN_DPI, min(dpi - 1, int(dpi * math.sqrt(MAX_FIGURE_BYTES / len(data)) * 0.95)))
            data = _palette_png(fig, dpi, (256, *FALLBACK_COLOURS) if dpi == MIN_DPI else (256,))
        if len(data) > MAX_FIGURE_BYTES:
            log.warning("%s: %d bytes at %d dpi, over the %d-byte budget", name, len(data), dpi, MAX_FIGURE_BYTES)
        (directory / name).write_bytes(data)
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
