"""light_shift_maps.png on a tiny hand-made sweep: which views it shows (the fixed rule), which job of each method it
reads, that the PNG stays within its byte budget, that its panels file redraws it once predictions are deleted; the
sweep's own callback builds it as task=report does."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from PIL import Image

from pico_lab.evaluation.predictions import PredictionWriter, load_predictions
from pico_lab.reports.figures import FigureError
from pico_lab.reports.light_shift_figure import (
    Example,
    LightShiftFigure,
    choose_examples,
    load_panels,
    sweep_predictions,
    write_light_shift_figure,
)
from pico_lab.tasks.report import report_sweep

LIGHTS = ("I01", "I04", "I07", "I10")
SPLIT = {"train": ["I01", "I10"], "heldout": ["I04", "I07"]}
# Ground-truth pixels of each NG (object, view) under I01 (other lights: 1 px, so only I01 decides). Ring: NG_b's two
# views tie at 5 px -> the smaller view, A000; Tube: NG_a A060 has the most (6 px).
AREA = {
    "Ring": {("NG_a", "A000"): 3, ("NG_b", "A000"): 5, ("NG_b", "A060"): 5},
    "Tube": {("NG_a", "A000"): 2, ("NG_a", "A060"): 6, ("NG_b", "A060"): 4},
}


def write_job(job, data, method: str, seed: int, offset: float, predictions: bool = True) -> None:
    (job / ".hydra").mkdir(parents=True)
    OmegaConf.save(OmegaConf.create({"seed": seed}), job / ".hydra" / "config.yaml")
    OmegaConf.save(OmegaConf.create({"hydra": {"runtime": {"choices": {"method": method}}}}),
                   job / ".hydra" / "hydra.yaml")
    if not predictions:
        return
    writer = PredictionWriter(job / "predictions")
    rng = np.random.default_rng(seed)
    for category, views in AREA.items():
        for (obj, view), area in [*views.items(), (("Good", "A000"), 0)]:
            for light in LIGHTS:
                path = data / category / obj / f"{view}_{light}.png"
                path.parent.mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(path), np.full((16, 16, 3), 40 * (1 + LIGHTS.index(light)), np.uint8))
                mask = np.zeros(256, np.float32)
                mask[: area if light == "I01" else min(area, 1)] = 1.0
                values = rng.random(256).astype(np.float32) + offset + mask
                ng = int(area > 0)
                writer.append({
                    "anomaly_map": torch.from_numpy(values.reshape(1, 1, 16, 16)),
                    "mask": torch.from_numpy(mask.reshape(1, 1, 16, 16)), "pred_score": torch.tensor([values.max()]),
                    "label": torch.tensor([ng]), "object_label": torch.tensor([ng]), "category": [category],
                    "object": [obj], "view": [view], "illumination": [light], "path": [str(path)], "mask_path": [""],
                })
    writer.close({"image_threshold": 1.0, "data_root": str(data.resolve()), "illumination_split": SPLIT,
                  "settings": {"bootstrap_samples": 0, "per_image": False, "legacy_aupro": False}})


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("light_shift")
    data = root / "data"
    write_job(root / "method=patchcore,seed=1", data, "patchcore", 1, offset=5.0)
    write_job(root / "method=patchcore,seed=0", data, "patchcore", 0, offset=0.0)
    write_job(root / "method=dinomaly,seed=0", data, "dinomaly", 0, offset=2.0)
    write_job(root / "method=msflow,seed=0", data, "msflow", 0, offset=0.0, predictions=False)  # maps deleted
    return root


def test_the_examples_follow_the_fixed_rule(sweep):
    pred = load_predictions(sweep / "method=patchcore,seed=0" / "predictions")
    assert choose_examples(pred, "I01") == [Example("Ring", "NG_b", "A000"), Example("Tube", "NG_a", "A060")]


def test_each_method_with_predictions_shows_its_lowest_seed(sweep):
    methods = sweep_predictions(sweep, "method", ["patchcore", "dinomaly", "msflow"])
    assert list(methods) == ["patchcore", "dinomaly"]  # msflow has no predictions left
    seed, pred = methods["patchcore"]
    assert seed == 0 and pred.directory == sweep / "method=patchcore,seed=0" / "predictions"


def test_the_png_is_a_palette_image_within_its_byte_budget(sweep, tmp_path):
    full = write_light_shift_figure(sweep, tmp_path / "full.png", method_order=["patchcore", "dinomaly"])
    small = write_light_shift_figure(sweep, tmp_path / "small.png", max_bytes=15_000)
    big, little = Image.open(full), Image.open(small)
    assert full.stat().st_size <= 300_000 and small.stat().st_size <= 15_000
    assert big.mode == little.mode == "P"
    # 2 rows x (3 image + 2 methods x 4 lights) columns at 1 inch and 110 dpi, plus margins: wider than tall
    assert 1_000 < big.width <= 1_400 and 250 < big.height <= 500 and big.width > 2 * big.height
    assert little.width < big.width and abs(little.width / little.height - big.width / big.height) < 0.05


def test_the_panels_file_redraws_the_same_figure_once_predictions_are_deleted(sweep, tmp_path):
    copy = tmp_path / "sweep"
    shutil.copytree(sweep, copy, ignore=shutil.ignore_patterns("light_shift_maps.*"))
    first = write_light_shift_figure(copy, method_order=["patchcore", "dinomaly"]).read_bytes()
    store = copy / "light_shift_maps.npz"
    layout, images, _, panels = load_panels(store)
    assert layout.examples == (Example("Ring", "NG_b", "A000"), Example("Tube", "NG_a", "A060"))
    assert {m: p.seed for m, p in panels.items()} == {"patchcore": 0, "dinomaly": 0}
    assert images.shape == (2, 3, 64, 64, 3) and panels["patchcore"].steps.shape == (2, 4, 64, 64)
    assert store.stat().st_size < 100_000
    # One colour scale from the smallest to the largest value shown (area-averaged, so within the maps' range).
    pred = load_predictions(sweep / "method=dinomaly,seed=0" / "predictions")
    p = panels["dinomaly"]
    assert p.low >= float(np.min(pred.maps)) and p.high <= float(np.max(pred.maps))
    assert np.ptp(p.steps) == 255
    kept = store.stat().st_mtime_ns
    assert write_light_shift_figure(copy, method_order=["patchcore", "dinomaly"]).read_bytes() == first
    assert store.stat().st_mtime_ns == kept  # the same panels again: the file is not rewritten (no new zip times)
    for job in copy.iterdir():
        shutil.rmtree(job / "predictions", ignore_errors=True)
    assert write_light_shift_figure(copy, method_order=["patchcore", "dinomaly"]).read_bytes() == first


def test_a_lower_seed_replaces_the_kept_panels(tmp_path):
    data = tmp_path / "data"
    write_job(tmp_path / "method=patchcore,seed=2", data, "patchcore", 2, offset=5.0)
    write_light_shift_figure(tmp_path)
    shutil.rmtree(tmp_path / "method=patchcore,seed=2" / "predictions")
    write_job(tmp_path / "method=dinomaly,seed=1", data, "dinomaly", 1, offset=2.0)
    write_light_shift_figure(tmp_path, method_order=["patchcore", "dinomaly"])
    assert {m: p.seed for m, p in load_panels(tmp_path / "light_shift_maps.npz")[3].items()} == \
        {"patchcore": 2, "dinomaly": 1}
    write_job(tmp_path / "method=patchcore,seed=0", data, "patchcore", 0, offset=0.0)
    write_light_shift_figure(tmp_path, method_order=["patchcore", "dinomaly"])
    panels = load_panels(tmp_path / "light_shift_maps.npz")[3]
    assert {m: (p.seed, p.job) for m, p in panels.items()} == \
        {"patchcore": (0, "method=patchcore,seed=0"), "dinomaly": (1, "method=dinomaly,seed=1")}
    assert panels["patchcore"].low < 1.0  # seed 0's maps (offset 0), not seed 2's (offset 5)


def test_a_damaged_panels_file_is_one_line(tmp_path):
    write_job(tmp_path / "method=pico_full,seed=0", tmp_path / "data", "pico_full", 0, 0.0, predictions=False)
    (tmp_path / "light_shift_maps.npz").write_bytes(b"not a zip")
    with pytest.raises(FigureError, match=r"light_shift_maps.npz: not the light-shift figure's panels") as err:
        LightShiftFigure().build(tmp_path)
    assert "\n" not in str(err.value)


def test_no_predictions_no_figure(tmp_path):
    write_job(tmp_path / "method=pico_full,seed=0", tmp_path / "data", "pico_full", 0, 0.0, predictions=False)
    assert LightShiftFigure().build(tmp_path) == []
    assert not (tmp_path / "light_shift_maps.png").exists()


@pytest.mark.slow
def test_the_sweeps_callback_builds_it_as_task_report_does(sweep):
    """The experiment's own hydra.callbacks, rebuilt through the stored-config gate."""
    callbacks = OmegaConf.load("conf/experiment/light_shift.yaml").hydra.callbacks
    OmegaConf.save(OmegaConf.create({"hydra": {"callbacks": {"maps_figure": callbacks.maps_figure}}}),
                   sweep / "multirun.yaml")
    written = report_sweep(sweep)
    assert sweep / "light_shift_maps.png" in written
    assert (sweep / "light_shift_maps.png").stat().st_size <= 300_000
