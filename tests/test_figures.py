"""The run figures a person reads: titled columns, view/light codes and scores, a colour bar, the truth's
outline on the map, per-class AUC in the ROC legend, and a refusal instead of blank panels."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from matplotlib.collections import LineCollection
from matplotlib.contour import ContourSet

from pico_lab.evaluation.predictions import PredictionWriter, load_predictions
from pico_lab.reports.figures import FigureError, qualitative_figure, roc_figure, run_figures


@pytest.fixture
def predictions(tmp_path):
    """Two classes x (2 normal + 2 anomalous objects) x 2 views, real PNG files, maps bright on the defect."""
    rng = np.random.default_rng(0)
    writer = PredictionWriter(tmp_path / "predictions")
    for category in ("Cube", "Ring"):
        for obj in range(4):
            anomalous = obj >= 2
            for view in ("A000", "A060"):
                path = tmp_path / "images" / category / f"{obj:03d}_{view}_I01.png"
                path.parent.mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(path), rng.integers(0, 255, (20, 20, 3), dtype=np.uint8))
                mask = np.zeros((1, 1, 16, 16), np.float32)
                if anomalous:
                    mask[..., 4:9, 5:11] = 1
                amap = rng.random((1, 1, 16, 16)).astype(np.float32) * 0.3 + mask
                writer.append({
                    "anomaly_map": amap, "mask": mask, "pred_score": np.array([amap.max() + 0.01 * obj]),
                    "label": np.array([int(anomalous)]), "object_label": np.array([int(anomalous)]),
                    "category": [category], "object": [f"{obj:03d}"], "view": [view], "illumination": ["I01"],
                    "path": [str(path)],
                })
    writer.close()
    return load_predictions(tmp_path / "predictions")


def test_qualitative_figure_has_titles_codes_scores_colour_bar_and_outline(predictions):
    fig = qualitative_figure(predictions)
    grid = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
    titles = [ax.get_title() for ax in grid[:4]]
    assert titles == ["normal", "anomalous", "predicted map (outline: truth)", "ground truth"]
    assert "A000 I01" in grid[0].get_xlabel() and "score" in grid[0].get_xlabel()
    assert "obj 002" in grid[1].get_xlabel() or "obj 003" in grid[1].get_xlabel()
    assert grid[0].get_ylabel() == "Cube"
    colour_bars = [ax for ax in fig.axes if ax.get_label() == "<colorbar>"]
    assert len(colour_bars) == 1 and "anomaly score" in colour_bars[0].get_ylabel()
    map_panel = grid[2]
    assert any(isinstance(c, (ContourSet, LineCollection)) for c in map_panel.collections), "truth outline on map"


def test_roc_legend_carries_each_class_auc(predictions):
    fig = roc_figure(predictions)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == ["Cube (AUC 100.0)", "Ring (AUC 100.0)"]


def test_unreadable_images_are_refused_not_drawn_blank(predictions, tmp_path):
    for png in (tmp_path / "images").rglob("*.png"):
        png.unlink()
    with pytest.raises(FigureError, match="cannot read image"):
        run_figures(predictions)


def test_the_defect_type_figure_groups_rows_by_type(predictions):
    from pico_lab.reports.figures import defect_type_figure

    assert defect_type_figure(predictions) is None  # no types recorded (real M2AD): no figure
    predictions.meta["defect_types"] = [["Cube", "002", "crack"], ["Cube", "003", "stain"],
                                        ["Ring", "002", "crack"], ["Ring", "003", "crack"]]
    fig = defect_type_figure(predictions, per_type=3)
    grid = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
    labels = [ax.get_ylabel() for ax in grid[::4]]
    assert labels == ["crack\nCube", "crack\nRing", "stain\nCube"]  # one row per class and type
    assert "obj 003" in grid[9].get_xlabel()  # the stain row shows the stained object
