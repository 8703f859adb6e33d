"""The run figures a person reads: titled columns, view/light codes and scores, a colour bar, the truth's
outline on the map, per-class AUC in the ROC legend, and a refusal instead of blank panels; a title naming the
model, run and threshold, scores at one precision, no text clipped or over another panel, the normal panel at the
anomalous one's view and light, files a reviewer can paste (<= 300 KB)."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest
from matplotlib.collections import LineCollection
from matplotlib.contour import ContourSet

from pico_lab.evaluation.predictions import PredictionWriter, load_predictions
from pico_lab.reports.figures import (
    FigureError,
    defect_type_figure,
    qualitative_figure,
    roc_figure,
    run_figures,
    save_figures,
)


def _write(tmp_path, classes=("Cube", "Ring"), lights=("I01",), size=16, normal_lights=None, meta=None):
    """Per class 2 normal + 2 anomalous objects x 2 views x ``lights``, real PNG files, maps bright on the defect.

    The defect is larger under the last light (so the largest-defect rows show it); normal objects are imaged
    under ``normal_lights`` (default: every light)."""
    rng = np.random.default_rng(0)
    writer = PredictionWriter(tmp_path / "predictions")
    for category in classes:
        for obj in range(4):
            anomalous = obj >= 2
            for view in ("A000", "A060"):
                for k, light in enumerate(lights):
                    if not anomalous and light not in (normal_lights or lights):
                        continue
                    path = tmp_path / "images" / category / f"{obj:03d}_{view}_{light}.png"
                    path.parent.mkdir(parents=True, exist_ok=True)
                    cv2.imwrite(str(path), rng.integers(0, 255, (size + 4, size + 4, 3), dtype=np.uint8))
                    mask = np.zeros((1, 1, size, size), np.float32)
                    if anomalous:
                        mask[..., size // 4 : size // 2 + k + 1, size // 3 : 2 * size // 3] = 1
                    amap = rng.random((1, 1, size, size)).astype(np.float32) * 0.3 + mask
                    writer.append({
                        "anomaly_map": amap, "mask": mask, "pred_score": np.array([amap.max() + 0.01 * obj]),
                        "label": np.array([int(anomalous)]), "object_label": np.array([int(anomalous)]),
                        "category": [category], "object": [f"{obj:03d}"], "view": [view], "illumination": [light],
                        "path": [str(path)],
                    })
    writer.close(meta)
    return load_predictions(tmp_path / "predictions")


@pytest.fixture
def predictions(tmp_path):
    """Two classes x (2 normal + 2 anomalous objects) x 2 views, one light."""
    return _write(tmp_path)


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
    assert defect_type_figure(predictions) is None  # no types recorded (real M2AD): no figure
    predictions.meta["defect_types"] = [["Cube", "002", "crack"], ["Cube", "003", "stain"],
                                        ["Ring", "002", "crack"], ["Ring", "003", "crack"]]
    fig = defect_type_figure(predictions, per_type=3)
    grid = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
    labels = [ax.get_ylabel() for ax in grid[::4]]
    assert labels == ["crack\nCube", "crack\nRing", "stain\nCube"]  # one row per class and type
    assert "obj 003" in grid[9].get_xlabel()  # the stain row shows the stained object


def _typed(pred):
    pred.meta["defect_types"] = [["Cube", "002", "crack"], ["Cube", "003", "stain"],
                                 ["Ring", "002", "crack"], ["Ring", "003", "crack"]]
    return pred


def _overlap(a, b, tolerance: float = 0.5) -> bool:
    """Whether two display-space boxes share more than a ``tolerance``-pixel strip."""
    return min(a.x1, b.x1) - max(a.x0, b.x0) > tolerance and min(a.y1, b.y1) - max(a.y0, b.y0) > tolerance


def _texts(ax):
    """The texts an axes draws: visible non-empty tick labels, title, axis labels."""
    ticks = [t for t in ax.get_xticklabels() + ax.get_yticklabels() if t.get_visible() and t.get_text()]
    labels = [ax.title, ax.xaxis.label, ax.yaxis.label]
    return ticks + [t for t in labels if t.get_visible() and t.get_text()]


@pytest.mark.parametrize("draw", [qualitative_figure, lambda p: defect_type_figure(_typed(p))],
                         ids=["qualitative", "defect_types"])
def test_no_text_is_clipped_or_drawn_over_another_panel(predictions, draw):
    """The renderer's boxes: every axes (its tight box: ticks, labels, title) inside the figure, every tick label,
    title and axis label clear of every other axes, the suptitle clear of all."""
    fig = draw(predictions)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    page = fig.bbox
    for ax in fig.axes:
        box = ax.get_tightbbox(renderer)
        assert box.x0 >= page.x0 - 0.5 and box.y0 >= page.y0 - 0.5, f"{ax.get_label() or ax} clipped (left/bottom)"
        assert box.x1 <= page.x1 + 0.5 and box.y1 <= page.y1 + 0.5, f"{ax.get_label() or ax} clipped (right/top)"
        for text in _texts(ax):
            extent = text.get_window_extent(renderer)
            for other in fig.axes:
                if other is not ax:
                    assert not _overlap(extent, other.get_window_extent(renderer)), (
                        f"{text.get_text()!r} of {ax.get_label() or ax} overlaps {other.get_label() or other}")
    assert fig.get_suptitle(), "the figure has a title"
    title = fig._suptitle.get_window_extent(renderer)
    assert page.x0 <= title.x0 and title.x1 <= page.x1 and title.y1 <= page.y1 + 0.5, "the title is not clipped"
    assert not any(_overlap(title, ax.get_window_extent(renderer)) for ax in fig.axes)


def _shown(ax) -> tuple[str, str]:
    """(view, light) of a panel's caption ``obj <object> <view> <light>``."""
    return tuple(ax.get_xlabel().splitlines()[0].split()[2:4])


def test_the_normal_panel_shows_the_anomalous_view_under_its_light(tmp_path):
    """The largest defects are under I02; the normal beside each is the same view under I02 (not I01 first)."""
    pred = _write(tmp_path, lights=("I01", "I02"))
    fig = qualitative_figure(pred)
    grid = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
    rows = [grid[i : i + 4] for i in range(0, len(grid), 4)]
    assert [_shown(row[1])[1] for row in rows] == ["I02"] * len(rows), "the largest defects are the I02 ones"
    for normal, anomalous, *_ in rows:
        assert _shown(normal) == _shown(anomalous)
        assert "no normal" not in normal.get_xlabel()


def test_a_normal_panel_under_another_light_says_so(tmp_path):
    pred = _write(tmp_path, lights=("I01", "I02"), normal_lights=("I01",))
    fig = qualitative_figure(pred)
    grid = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
    normal, anomalous = grid[0], grid[1]
    assert _shown(anomalous)[1] == "I02" and _shown(normal) == (_shown(anomalous)[0], "I01")
    assert f"no normal at {' '.join(_shown(anomalous))}" in normal.get_xlabel()


def test_the_title_names_model_run_and_threshold_and_scores_share_one_precision(tmp_path):
    (tmp_path / ".hydra").mkdir()
    (tmp_path / ".hydra" / "config.yaml").write_text(
        "model:\n  _target_: baselines.patchcore.model.PatchCore\n  backbone:\n    _target_: x.Dino\n")
    pred = _write(tmp_path, meta={"image_threshold": 0.61234})
    for fig in (qualitative_figure(pred), defect_type_figure(_typed(pred))):
        fig.canvas.draw()
        title = fig.get_suptitle()
        assert "PatchCore" in title and tmp_path.name in title and "image threshold 0.612" in title
        grid = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
        scores = [m for ax in grid for m in re.findall(r"score (\S+)", ax.get_xlabel())]
        assert len(scores) == 2 * len(grid) // 4 and all(re.fullmatch(r"\d+\.\d{3}", s) for s in scores), scores
        (bar,) = [ax for ax in fig.axes if ax.get_label() == "<colorbar>"]
        assert bar.get_ylabel() == "anomaly score (map)"
        ticks = [t.get_text() for t in bar.get_yticklabels() if t.get_text()]
        assert ticks and all(re.fullmatch(r"\d+\.\d{3}", t) for t in ticks), ticks
    assert qualitative_figure(pred, title="PatchCore, seed 0").get_suptitle() == "PatchCore, seed 0"
    del pred.meta["image_threshold"]
    assert "image threshold none" in qualitative_figure(pred).get_suptitle()


@pytest.mark.slow
def test_saved_figures_fit_300_kb(tmp_path, caplog):
    """Six rows of 64 px noise images (less compressible than renders) fit at full resolution; twelve fit too,
    at a lower one."""
    pred = _typed(_write(tmp_path, classes=("C0", "C1", "C2"), size=64))
    pred.meta["defect_types"] = [[f"C{i}", o, t] for i in range(3) for o, t in (("002", "crack"), ("003", "dent"))]
    paths = save_figures(run_figures(pred), tmp_path / "out")
    assert sorted(p.name for p in paths) == ["defect_types.png", "qualitative.png", "roc.png"]
    for path in paths:
        picture = cv2.imread(str(path))
        assert picture is not None and picture.shape[1] == 990, f"{path.name}: 9 in at 110 dpi"
        assert path.stat().st_size <= 300_000, f"{path.name}: {path.stat().st_size} bytes"
    crowded = _write(tmp_path / "crowded", classes=tuple(f"C{i}" for i in range(6)), size=64)
    (path,) = save_figures({"qualitative.png": qualitative_figure(crowded)}, tmp_path / "crowded_out")
    assert path.stat().st_size <= 300_000 and "over the" not in caplog.text


def test_the_predict_overlay_labels_its_colour_bar_and_keeps_every_text_whole(monkeypatch):
    """``task=predict``'s overlay of a small image: every text cv2 draws lies whole inside the canvas it is drawn
    on (its box from cv2.getTextSize), the bar is labelled, its ticks at the figures' one precision."""
    from pico_lab.tasks import predict

    drawn = []
    put_text = cv2.putText

    def recording(canvas, text, org, font, scale, colour, thickness=1, *args):
        (w, h), base = cv2.getTextSize(text, font, scale, thickness)
        drawn.append((text, org[0] >= 0 and org[1] - h >= 0 and org[0] + w <= canvas.shape[1]
                      and org[1] + base <= canvas.shape[0]))
        return put_text(canvas, text, org, font, scale, colour, thickness, *args)

    monkeypatch.setattr(cv2, "putText", recording)
    rgb = np.random.default_rng(0).random((50, 60, 3)).astype(np.float32)
    colour = predict.colourise(rgb[..., 0], 0.1, 0.7)
    caption = "score 0.5123 > threshold 0.4000: anomalous"
    out = predict.annotated_overlay(rgb, colour, 0.1, 0.7, caption)
    texts = [t for t, _ in drawn]
    assert sorted(texts) == sorted(["0.700", "0.400", "0.100", "anomaly score", caption]), texts
    assert all(whole for _, whole in drawn), drawn
    assert out.shape[0] > 50 and out.shape[1] > 60 and out.dtype == np.uint8
