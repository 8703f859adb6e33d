"""Scores standardised per class and light by normal calibration starts (pico_lab/active/score_reference.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pico_lab.active.score_reference import ScoreReference


def _calibration(rng, cells: dict[tuple[str, str], tuple[float, float, int]]):
    scores, categories, rigs = [], [], []
    for (category, rig), (mean, std, n) in cells.items():
        scores += list(rng.normal(mean, std, n))
        categories += [category] * n
        rigs += [rig] * n
    return scores, categories, rigs


def test_each_cell_of_normals_is_standardised_to_zero_mean_unit_std():
    rng = np.random.default_rng(0)
    cells = {("Cube", "X01"): (0.8, 0.05, 30), ("Cube", "X02"): (1.05, 0.04, 30), ("Ring", "X01"): (0.3, 0.1, 30)}
    scores, categories, rigs = _calibration(rng, cells)
    reference = ScoreReference.fit(scores, categories, rigs, ["category", "rig"], 5)
    for category, rig in cells:
        own = [reference.standardise(s, c, r) for s, c, r in zip(scores, categories, rigs) if (c, r) == (category, rig)]
        assert np.mean(own) == pytest.approx(0.0, abs=1e-9) and np.std(own, ddof=1) == pytest.approx(1.0)
        assert reference.level(category, rig) == "category/rig"
    # a defect under the glare rig (0.91) is far out for X01's normals but ordinary for X02's
    assert reference.standardise(0.91, "Cube", "X01") > 2 > reference.standardise(0.91, "Cube", "X02")


def test_a_light_or_class_without_enough_starts_falls_back_to_fewer_keys():
    rng = np.random.default_rng(1)
    scores, categories, rigs = _calibration(rng, {("Cube", "I01"): (0.5, 0.1, 20), ("Cube", "X01"): (0.9, 0.1, 3),
                                                  ("Ring", "I01"): (0.2, 0.1, 20)})
    reference = ScoreReference.fit(scores, categories, rigs, ["category", "rig"], 5)
    assert reference.level("Cube", "I01") == "category/rig"
    assert reference.level("Cube", "X01") == "category"  # 3 starts < min_cases
    assert reference.level("Cube", "X02") == "category"  # a light held out of calibration
    assert reference.level("Tube", "I01") == "all"  # a class without calibration starts
    cube = [s for s, c in zip(scores, categories) if c == "Cube"]
    assert reference.standardise(1.0, "Cube", "X02") == pytest.approx((1.0 - np.mean(cube)) / np.std(cube, ddof=1))
    assert ScoreReference.from_dict(reference.to_dict()) == reference


def test_no_keys_keeps_the_raw_scores_order_and_nan_starts_are_left_out():
    scores, categories, rigs = [0.2, 0.5, math.nan, 0.9, 0.4], ["A", "B", "A", "A", "B"], ["I01"] * 5
    reference = ScoreReference.fit(scores, categories, rigs, [], 5)
    assert reference.cells["all"][""][2] == 4
    raw = [0.1, 0.7, 0.3, 1.2]
    z = [reference.standardise(s, c, "X01") for s, c in zip(raw, "ABAB")]
    assert np.argsort(z).tolist() == np.argsort(raw).tolist()


@pytest.mark.parametrize(
    ("by", "min_cases", "match"), [(["light"], 5, "distinct"), (["rig", "rig"], 5, "distinct"), (["rig"], 1, "min")]
)
def test_bad_settings_are_refused(by, min_cases, match):
    with pytest.raises(ValueError, match=match):
        ScoreReference.fit([0.1, 0.2], ["A", "A"], ["I01", "I01"], by, min_cases)


def test_too_few_scored_starts_are_refused():
    with pytest.raises(ValueError, match="at least 2"):
        ScoreReference.fit([0.1, math.nan], ["A", "A"], ["I01", "I01"], ["rig"], 2)


def test_a_bad_active_score_reference_is_a_config_error_that_names_the_key():
    from omegaconf import OmegaConf

    from pico_lab.active.experiment import reference_settings
    from pico_lab.tasks.common import ConfigError

    assert reference_settings(OmegaConf.create({})) == (["category", "rig"], 5)
    with pytest.raises(ConfigError, match="active.score_reference.by"):
        reference_settings(OmegaConf.create({"score_reference": {"by": "rig"}}))
