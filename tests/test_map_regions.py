"""map_regions.csv: region shares and mean maps per (class, light), on a hand-made job whose dark backdrop scores
above its defects, so every number is known by construction."""

from __future__ import annotations

import copy
from types import SimpleNamespace

import cv2
import numpy as np
import pandas as pd
import pytest
import torch
from omegaconf import OmegaConf

from pico_lab.configs import compose_config
from pico_lab.errors import ConfigError
from pico_lab.evaluation.evaluator import Evaluator
from pico_lab.evaluation.predictions import PredictionWriter, load_predictions
from pico_lab.reports.map_regions import MapRegions, RegionSettings, map_regions, write_map_regions
from pico_lab.reuse import comparable
from pico_lab.runs import task_config
from pico_lab.tasks.report import report_run

SPLIT = {"train": ["I01"], "heldout": ["I04"]}
# 8x8 images. Luma: I04 columns 0-3 black (dark, 32 px), both lights column 7 white (saturated, 8 px), else 128.
# Map values (exact in float16): dark 0.875, saturated 0.25, other 0.125, defect DEFECT[object].
# NG_1: defect rows 2-3, columns 4-5 (4 px) at 0.5; NG_2: row 5, columns 4-5 (2 px) at 0.75; Good: no defect.
DARK, SATURATED, OTHER = 0.875, 0.25, 0.125
DEFECT = {"NG_1": ((slice(2, 4), slice(4, 6)), 0.5), "NG_2": ((slice(5, 6), slice(4, 6)), 0.75)}


def luma_of(light: str) -> np.ndarray:
    grey = np.full((8, 8), 128, np.uint8)
    grey[:, 7] = 255
    if light == "I04":
        grey[:, :4] = 0
    return grey


def write_job(job, split=SPLIT) -> None:
    """Ring: NG_1, NG_2 and Good under I01 and I04, one view each; the images as PNGs under job/data."""
    root = job / "data"
    writer = PredictionWriter(job / "predictions")
    for obj in ("Good", "NG_1", "NG_2"):
        for light in ("I01", "I04"):
            grey = luma_of(light)
            path = root / "Ring" / obj / f"A000_{light}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(path), np.repeat(grey[:, :, None], 3, axis=2))
            values = np.where(grey == 0, DARK, np.where(grey == 255, SATURATED, OTHER)).astype(np.float32)
            mask = np.zeros((8, 8), np.float32)
            if obj in DEFECT:
                where, level = DEFECT[obj]
                mask[where], values[where] = 1.0, level
            ng = int(obj in DEFECT)
            writer.append({
                "anomaly_map": torch.from_numpy(values[None, None]), "mask": torch.from_numpy(mask[None, None]),
                "pred_score": torch.tensor([float(values.max())]), "label": torch.tensor([ng]),
                "object_label": torch.tensor([ng]), "category": ["Ring"], "object": [obj], "view": ["A000"],
                "illumination": [light], "path": [str(path)], "mask_path": [""],
            })
    meta = {"image_threshold": 0.5, "data_root": str(root.resolve()), "settings": {"bootstrap_samples": 0}}
    if split is not None:
        meta["illumination_split"] = split
    writer.close(meta)


@pytest.fixture
def job(tmp_path):
    write_job(tmp_path)
    return tmp_path


def rows(frame: pd.DataFrame) -> dict:
    return {(r.illumination, r.images): r for r in frame.itertuples()}


def test_the_numbers_come_out_as_constructed(job):
    frame = map_regions(load_predictions(job / "predictions"))
    got = rows(frame)
    assert list(got) == [("I01", "anomalous"), ("I01", "normal"), ("I04", "anomalous"), ("I04", "normal")]
    heldout = got["I04", "anomalous"]  # two NG images: 6 defect, 64 dark, 16 saturated, 42 other of 128 pixels
    assert (heldout.role, heldout.n_images) == ("held out", 2)
    assert (heldout.share_defect, heldout.share_dark, heldout.share_saturated, heldout.share_other) == pytest.approx(
        (6 / 128, 64 / 128, 16 / 128, 42 / 128))
    assert heldout.map_defect == pytest.approx((4 * 0.5 + 2 * 0.75) / 6)  # pooled over the defect pixels
    assert (heldout.map_dark, heldout.map_saturated, heldout.map_other) == pytest.approx((DARK, SATURATED, OTHER))
    # every dark pixel (32 per image) is above its image's defect mean (0.5, 0.75), nothing else is
    assert heldout.above_defect == pytest.approx(64 / (60 + 62)) and heldout.above_defect_dark == pytest.approx(1.0)
    train = got["I01", "anomalous"]
    assert train.role == "train" and train.share_dark == 0 and np.isnan(train.map_dark)
    assert train.above_defect == 0 and np.isnan(train.above_defect_dark)  # no pixel above: no share of them
    normal = got["I04", "normal"]
    assert (normal.n_images, normal.share_defect, normal.share_dark) == (1, 0, pytest.approx(0.5))
    assert np.isnan(normal.map_defect) and np.isnan(normal.above_defect) and normal.map_dark == pytest.approx(DARK)
    assert set(frame["dark_luma"]) == {20} and set(frame["saturated_luma"]) == {250}


def test_thresholds_move_pixels_between_regions(job):
    pred = load_predictions(job / "predictions")
    got = rows(map_regions(pred, RegionSettings(dark_luma=0, saturated_luma=256, chunk=1)))
    heldout = got["I04", "anomalous"]  # nothing is below luma 0 or at 256: all non-defect pixels are "other"
    assert heldout.share_dark == 0 and heldout.share_saturated == 0 and heldout.share_other == pytest.approx(122 / 128)
    assert heldout.map_other == pytest.approx((64 * DARK + 16 * SATURATED + 42 * OTHER) / 122)
    chunked = map_regions(pred, RegionSettings(chunk=1))
    pd.testing.assert_frame_equal(chunked, map_regions(pred, RegionSettings(chunk=64)))  # streaming changes nothing


def test_no_split_no_file(tmp_path):
    write_job(tmp_path, split=None)
    assert write_map_regions(load_predictions(tmp_path / "predictions"), tmp_path) is None
    assert not (tmp_path / "map_regions.csv").exists()


def test_report_writes_it_with_the_runs_thresholds(job):
    (job / ".hydra").mkdir()
    OmegaConf.save(OmegaConf.create({"callbacks": {"map_regions": {"_target_": "x", "dark_luma": 0}}}),
                   job / ".hydra" / "config.yaml")
    written = report_run(job)
    assert job / "map_regions.csv" in written
    table = pd.read_csv(job / "map_regions.csv")
    assert set(table["dark_luma"]) == {0} and table["share_dark"].max() == 0


def test_the_callback_writes_it_after_the_evaluators_test_pass(job):
    evaluator = Evaluator(output_dir=str(job), figures=False)
    MapRegions(dark_luma=20, saturated_luma=250).on_test_end(
        SimpleNamespace(is_global_zero=True, callbacks=[evaluator]), None)
    table = pd.read_csv(job / "map_regions.csv", keep_default_na=False)
    assert len(table) == 4 and table.loc[2, "share_dark"] == 0.5


@pytest.mark.parametrize("values, message", [
    ({"dark": 3}, r"callbacks.map_regions.dark is not a map-regions setting \(did you mean 'dark_luma'\?\)"),
    ({"dark_luma": "20"}, r"callbacks.map_regions.dark_luma='20'; expected a number"),
    ({"dark_luma": 251}, r"expected 0 <= dark_luma <= saturated_luma <= 256"),
    ({"chunk": 0}, r"callbacks.map_regions.chunk=0; expected a positive integer"),
])
def test_bad_settings_are_one_line(values, message):
    with pytest.raises(ConfigError, match=message) as error:
        MapRegions(**values)
    assert "\n" not in str(error.value)


def test_the_default_config_builds_it_and_older_jobs_are_still_reused():
    cfg = compose_config(["+experiment=light_shift", "+method=patchcore", "seed=0"])
    assert cfg.callbacks.map_regions.dark_luma == 20 and cfg.callbacks.map_regions.saturated_luma == 250
    today = task_config(cfg)
    recorded = copy.deepcopy(today)
    del recorded["callbacks"]["map_regions"]  # a job recorded before the key existed: reuse still finds it
    assert comparable(recorded) == comparable(today)
    changed = copy.deepcopy(today)
    changed["callbacks"]["map_regions"]["dark_luma"] = 30  # other thresholds: another map_regions.csv
    assert comparable(recorded) != comparable(changed)
