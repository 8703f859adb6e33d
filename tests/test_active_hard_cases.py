"""The sim arm's hard-case gate: solvable by >= 200 well-lit defect pixels, defect-type quotas in the data set's
proportions (missing parts included), the type on every case, and the criteria in the case cache key."""

from __future__ import annotations

from collections import Counter
from types import SimpleNamespace

import numpy as np
import pytest

from pico_lab.active.cases import Case, settings_hash
from pico_lab.active.env import EnvContext, TooFewCases
from pico_lab.active.hard_cases import HardCaseCriteria, defect_visible, hard_reason, pick_hard_start, type_quotas
from pico_lab.active.poses import Pose
from pico_lab.active.runner import case_settings
from pico_lab.sim.dataset import SimDatasetConfig
from plugins.envs.sim_arm import SimArmEnv, defect_type_shares

# the defect types of PiCo-Sim small's 108 NG objects (data/pico_sim_small_d1ce515d79/manifest.json)
DATASET_TYPES = {"scratch": 11, "crack": 27, "stain": 17, "bump": 21, "missing": 32}
SIM = SimDatasetConfig(categories=("Car", "Cube"), image_size=96, shadow_size=256, cell={"offsamples": 0}).to_dict()


def _lit(pixels: int, well_lit: int, washed: float = 0.0) -> dict:
    return {"defect_pixels": pixels, "defect_well_lit": well_lit, "defect_washed_out": washed,
            "defect_glare": washed, "defect_shadow": 0.0, "object_glare": 0.0, "object_shadow": 0.0}


def test_a_defect_is_solvable_from_200_well_lit_pixels_not_from_its_visible_area():
    criteria = HardCaseCriteria()
    assert criteria.well_lit_pixels == 200
    # 900 pixels in view, none under glare or shadow by the old shares, but only 199 well lit: not solvable
    assert not defect_visible(_lit(900, 199), criteria)
    assert defect_visible(_lit(900, 200), criteria)
    hidden = {"0": _lit(0, 0), "30": _lit(900, 199)}
    assert pick_hard_start(hidden, 1, criteria, np.random.default_rng(0)) is None
    hidden["30"] = _lit(900, 200)
    assert pick_hard_start(hidden, 1, criteria, np.random.default_rng(0)) == ("0", "occluded")
    # washed out: at least half the visible defect not well lit (saturated here, so "glare")
    assert hard_reason(_lit(100, 50, 0.5), 1, criteria) == "glare"
    assert hard_reason(_lit(100, 51, 0.49), 1, criteria) is None
    # recorded data (no per-pixel measure) keep their own rule
    assert defect_visible({"defect_pixels": 60, "defect_glare": 0.0, "defect_shadow": 0.0}, criteria)


def test_defect_type_quotas_follow_the_data_sets_proportions_and_leave_no_type_out():
    assert type_quotas(100, DATASET_TYPES) == {"scratch": 10, "crack": 25, "stain": 16, "bump": 19, "missing": 30}
    assert type_quotas(10, DATASET_TYPES) == {"scratch": 1, "crack": 2, "stain": 2, "bump": 2, "missing": 3}
    assert type_quotas(5, DATASET_TYPES) == dict.fromkeys(DATASET_TYPES, 1)  # as many cases as types: one each
    assert sum(type_quotas(37, DATASET_TYPES).values()) == 37


def test_the_type_shares_are_the_data_sets_own_and_the_samplers_without_a_manifest(tmp_path):
    import json

    sim = SimDatasetConfig.from_dict(SIM)
    objects = [{"category": "Car", "status": "NG", "defect": {"type": t}} for t in ["missing"] * 3 + ["crack"]]
    objects += [{"category": "Dice", "status": "NG", "defect": {"type": "stain"}},  # another class: not counted
                {"category": "Car", "status": "Good", "defect": None}]
    (tmp_path / "manifest.json").write_text(json.dumps({"objects": objects}))
    shares, source = defect_type_shares(sim, tmp_path, ["Car", "Cube"])
    assert shares == {"scratch": 0.0, "crack": 0.25, "stain": 0.0, "bump": 0.0, "missing": 0.75}
    assert source.endswith("manifest.json")
    shares, source = defect_type_shares(sim, tmp_path / "absent", ["Car", "Cube"])  # Cube has no removable part
    assert source == "sampler" and shares["missing"] == pytest.approx(0.1) and shares["crack"] == pytest.approx(0.225)


def _stub_env(well_lit: int, shares: dict | None = None, criteria: dict | None = None) -> tuple[SimArmEnv, list]:
    """A sim arm whose ground truth is made up (no rendering): every defective object is hidden at 0 degrees,
    washed out at 30 and shows ``well_lit`` well-lit pixels at 60; every normal one is under glare at 0."""
    env = SimArmEnv(defect_type_shares=shares or DATASET_TYPES, criteria=criteria)
    env.setup(EnvContext(data={"sim": SIM}))
    made = []

    def make_object(station, category, status, index, seed, defect_type=None):
        made.append((category, status, index, defect_type))
        return SimpleNamespace(grasp_tilt=np.zeros(2)), None

    def survey(station, rig, label):
        if label:
            return {"0": _lit(0, 0), "30": _lit(400, 100, 0.75), "60": _lit(400, well_lit)}
        return {"0": {"object_pixels": 900, "object_glare": 0.2, "object_shadow": 0.0},
                "60": {"object_pixels": 900, "object_glare": 0.0, "object_shadow": 0.0}}

    env._station = lambda category: None
    env._make_object = make_object
    env._survey = survey
    return env, made


def test_the_gate_rejects_a_defect_with_199_well_lit_pixels_and_keeps_one_with_200():
    env, _ = _stub_env(199)
    with pytest.raises(TooFewCases) as caught:
        env.generate_cases(4, seed=0)
    assert caught.value.found[1] == [] and caught.value.stats["not_solvable"] > 0
    env, _ = _stub_env(200)
    cases, stats = env.generate_cases(4, seed=0)
    assert [c.label for c in cases] == [1, 0, 1, 0] and stats["not_solvable"] == 0
    assert all(c.truth["visible_poses"] == ["60"] for c in cases if c.label)


def test_every_case_records_its_defect_type_in_the_data_sets_proportions():
    env, made = _stub_env(250)
    cases, stats = env.generate_cases(20, seed=0)
    defective = [c for c in cases if c.label]
    assert Counter(c.defect_type for c in defective) == type_quotas(10, DATASET_TYPES)
    assert stats["types"] == type_quotas(10, DATASET_TYPES) == stats["type_quotas"]
    assert Counter(c.kind for c in defective) == {"hidden": 5, "washed_out": 5}
    assert all(c.defect_type == "" for c in cases if not c.label)
    # the type was asked of the object maker (so the defect is of that type), and missing parts only where the
    # class has a removable part (Car; the Cube has none)
    asked = {(cat, index): t for cat, status, index, t in made if status == "NG"}
    for case in defective:
        index = int(case.object.split("/")[1])
        assert asked[(case.category, index)] == case.defect_type == case.recipe["defect_type"]
    assert all(c.category == "Car" for c in defective if c.defect_type == "missing")
    # the case file keeps it; an older file without it reads as unknown
    again = Case.from_dict(defective[0].to_dict())
    assert again == defective[0] and again.defect_type
    older = {k: v for k, v in defective[0].to_dict().items() if k != "defect_type"}
    assert Case.from_dict(older).defect_type == ""


def test_the_case_cache_key_changes_with_the_criteria_and_the_type_shares():
    def key(**kw) -> str:
        env = SimArmEnv(**kw)
        env.setup(EnvContext(data={"sim": SIM}))
        return settings_hash(case_settings(env, 8, 0))

    base = key(defect_type_shares=DATASET_TYPES)
    assert base == key(defect_type_shares=DATASET_TYPES)
    assert base != key(defect_type_shares=DATASET_TYPES, criteria={"well_lit_pixels": 150})
    assert base != key(defect_type_shares=DATASET_TYPES, criteria={"brightness_floor": 20.0})
    assert base != key(defect_type_shares={**DATASET_TYPES, "missing": 0})
    env = SimArmEnv(defect_type_shares=DATASET_TYPES)
    env.setup(EnvContext(data={"sim": SIM}))
    assert env.settings()["criteria"]["well_lit_pixels"] == 200 and env.settings()["generator"] == 3
    with pytest.raises(ValueError, match="defect_type_shares"):
        SimArmEnv(defect_type_shares={"dent": 1.0}).setup(EnvContext(data={"sim": SIM}))


def test_a_rebuilt_case_makes_the_recorded_defect_type():
    """``_reset`` asks the object maker for the case's recorded type (older cases: none, drawn as then)."""
    env, _ = _stub_env(250)
    asked = []

    def make_object(station, category, status, index, seed, defect_type=None):
        asked.append((category, status, index, seed, defect_type))
        raise RuntimeError("made")

    env._make_object = make_object
    recipe = {"status": "NG", "index": 3, "seed": 0}
    for recorded in ({"defect_type": "missing"}, {}):
        case = Case("c", "sim_arm", "Car", "NG/0003", 1, Pose(0.0), "X01", "occluded", recipe={**recipe, **recorded})
        with pytest.raises(RuntimeError, match="made"):
            env._reset(case)
    assert asked == [("Car", "NG", 3, 0, "missing"), ("Car", "NG", 3, 0, None)]


def test_a_type_no_class_can_have_is_an_error_not_an_endless_search():
    from pico_lab.active.env import EnvError

    env = SimArmEnv(categories=["Cube"], defect_type_shares={"missing": 0.5, "crack": 0.5})
    env.setup(EnvContext(data={"sim": SIM}))
    with pytest.raises(EnvError, match=r"\['missing'\] defects, which none of the classes \['Cube'\]"):
        env.generate_cases(8, seed=0)
