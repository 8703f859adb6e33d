"""The lighting survey (pico_lab/active/survey.py) on a tiny PiCo-Sim set: 2 defective objects under 2 lights."""

from __future__ import annotations

import csv
import gzip
import io
import json
from pathlib import Path

import pytest

from pico_lab import registry
from pico_lab.active.hard_cases import HardCaseCriteria
from pico_lab.active.survey import SurveyError, SurveyRule, pair_summary, rule_outcome, run_survey
from pico_lab.sim.dataset import SimDatasetConfig, generate

# The plugins the task test composes import torch and torchvision, which crash (SIGSEGV) when first imported
# after an EGL context exists in the process: import them now, before any render (the CLI discovers them first).
registry.discover()

TINY = {"name": "survey", "categories": ["Car"], "good_objects": 1, "ng_objects": 2, "views": [90, 270],
        "illuminations": ["I04", "I07"], "image_size": 96, "shadow_size": 256, "cell": {"offsamples": 0},
        "min_visible_pixels": 30,
        "defects": {"scratch_length_mm": [20.0, 32.0], "scratch_width_mm": [2.0, 3.0], "crack_length_mm": [20.0, 34.0],
                    "crack_width_mm": [1.6, 2.4], "stain_radius_mm": [8.0, 12.0], "bump_radius_mm": [7.0, 10.0],
                    "bump_height_mm": [3.0, 5.0]}}  # PiCo-Sim small's (conf/data/sim/small.yaml)
CRITERIA = {"well_lit_pixels": 30, "hidden_pixels": 5}  # a 96-pixel image: smaller defects than at 256


def _rows(path: Path) -> list[dict]:
    return list(csv.DictReader(io.StringIO(gzip.decompress(path.read_bytes()).decode())))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    data_dir = tmp_path_factory.mktemp("data")
    generate(SimDatasetConfig.from_dict(TINY), data_dir / SimDatasetConfig.from_dict(TINY).directory_name())
    return data_dir


@pytest.fixture(scope="module")
def survey(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("survey")
    payload = run_survey(TINY, dataset, {"criteria": CRITERIA}, out, command="test")
    return out, payload


def test_every_defective_object_light_and_reachable_pose_is_surveyed(survey, dataset):
    out, payload = survey
    assert sorted(p.name for p in out.iterdir()) == ["pairs.csv.gz", "poses.csv.gz", "survey.json", "survey.md"]
    rows = _rows(out / "poses.csv.gz")
    # 2 NG objects x the set's 2 lights x 4 candidate poses (views 90, 270 and the two between them)
    assert len(rows) == 16 and {r["light"] for r in rows} == {"I04", "I07"}
    assert {r["object"] for r in rows} == {"001", "002"} and all(r["defect_type"] for r in rows)
    assert {(r["pose"], r["trained"]) for r in rows} == {("0", "0"), ("90", "1"), ("180", "0"), ("270", "1")}
    seen = [r for r in rows if r["reachable"] == "1" and int(r["defect_pixels"]) > 0]
    assert seen, "the defect is in view at some pose"
    for r in seen:  # the well-lit pixels are the defect pixels that are not washed out
        assert int(r["well_lit"]) <= int(r["defect_pixels"])
        assert float(r["washed_out"]) == pytest.approx(1 - int(r["well_lit"]) / int(r["defect_pixels"]), abs=1e-3)
        assert float(r["washed_out"]) >= max(float(r["saturated"]), float(r["dark"])) - 1e-9
    manifest = json.loads((dataset / SimDatasetConfig.from_dict(TINY).directory_name() / "manifest.json").read_text())
    types = {o["object"]: o["defect"]["type"] for o in manifest["objects"] if o["status"] == "NG"}
    assert {r["object"]: r["defect_type"] for r in rows} == types  # the data set's own defects
    assert payload["objects"] == 2 and payload["poses"] == 4 and payload["trained_poses"] == 2


def test_the_rule_outcome_is_recomputed_from_the_pose_rows(survey):
    out, payload = survey
    rows, pairs = _rows(out / "poses.csv.gz"), _rows(out / "pairs.csv.gz")
    assert len(pairs) == 4
    criteria = HardCaseCriteria(**CRITERIA)
    meets = {}
    for pair in pairs:
        key = (pair["object"], pair["light"])
        poses = [r for r in rows if (r["object"], r["light"]) == key and r["reachable"] == "1"]
        washed = {r["pose"] for r in poses if int(r["defect_pixels"]) >= criteria.hidden_pixels
                  and float(r["washed_out"]) >= criteria.washed_out_fraction}
        lit = {r["pose"] for r in poses if int(r["well_lit"]) >= criteria.well_lit_pixels}
        meets[(pair["object"], pair["light"])] = any(a != b for a in washed for b in lit)
        assert pair["meets_rule"] == str(int(meets[(pair["object"], pair["light"])]))
    share = sum(meets.values()) / len(meets)
    outcome = payload["outcome"]
    assert outcome["lights"] == ["I04", "I07"] and outcome["pairs"] == 4
    assert outcome["share"] == pytest.approx(share) and outcome["holds"] == (share >= 0.2)
    saved = json.loads((out / "survey.json").read_text())
    assert saved["outcome"] == outcome and saved["criteria"]["well_lit_pixels"] == 30
    assert "the rule holds" in (out / "survey.md").read_text() or "does not hold" in (out / "survey.md").read_text()


def test_pairs_need_two_different_poses_and_trained_poses_are_reported_apart():
    criteria = HardCaseCriteria(well_lit_pixels=200, hidden_pixels=20, washed_out_fraction=0.5)

    def row(obj, pose, trained, pixels, well_lit, washed, light="I04"):
        return {"category": "Car", "object": obj, "defect_type": "crack", "light": light, "pose": pose,
                "trained": trained, "reachable": 1, "defect_pixels": pixels, "well_lit": well_lit, "washed_out": washed}

    rows = [
        row("a", "0", 1, 500, 250, 0.5),  # washed out and well lit at the same pose only: not the case
        row("b", "0", 1, 300, 0, 1.0), row("b", "30", 0, 400, 400, 0.0),  # washed at a trained pose, lit between
        row("c", "0", 1, 300, 0, 1.0), row("c", "60", 1, 400, 400, 0.0),  # both at trained poses
        row("d", "0", 1, 10, 0, 1.0), row("d", "60", 1, 400, 400, 0.0),  # 10 pixels in view: hidden, not washed
        row("e", "0", 1, 300, 0, 1.0), row("e", "60", 1, 400, 400, 0.0, light="I01"),
    ]
    pairs = {(p["object"], p["light"]): p for p in pair_summary(rows, criteria)}
    assert [pairs[(o, "I04")]["meets_rule"] for o in "abcde"] == [0, 1, 1, 0, 0]
    assert [pairs[(o, "I04")]["meets_rule_trained"] for o in "abcde"] == [0, 0, 1, 0, 0]
    assert pairs[("b", "I04")]["well_lit_only_in_between"] == 1
    outcome = rule_outcome(list(pairs.values()), SurveyRule(("I04", "I07"), 0.2), criteria)
    assert outcome["pairs"] == 5 and outcome["meeting"] == 2 and outcome["share"] == 0.4
    assert outcome["lights_not_surveyed"] == ["I07"] and not outcome["holds"]  # a rule light never surveyed
    outcome = rule_outcome(list(pairs.values()), SurveyRule(("I04",), 0.4), criteria)
    assert outcome["holds"] and outcome["share_trained_only"] == 0.2 and not outcome["holds_trained_only"]


def test_an_object_that_does_not_rebuild_as_the_data_set_made_it_is_refused(dataset, tmp_path):
    root = dataset / SimDatasetConfig.from_dict(TINY).directory_name()
    copy = tmp_path / "data" / root.name
    copy.mkdir(parents=True)
    manifest = json.loads((root / "manifest.json").read_text())
    for record in manifest["objects"]:
        if record["status"] == "NG":
            record["defect"]["anchor_m"] = [0.0, 0.0, 0.0]
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(SurveyError, match="differs from the data set's"):
        run_survey(TINY, tmp_path / "data", {"criteria": CRITERIA}, tmp_path / "out", categories=["Car"],
                   objects_per_category=1)
    with pytest.raises(SurveyError, match="render the data set first"):
        run_survey(TINY, tmp_path / "nothing", {}, tmp_path / "out")


def test_the_survey_task_runs_from_its_experiment_config(dataset, tmp_path):
    from pico_lab.configs import compose_config
    from pico_lab.tasks.active import active_survey

    sim = [f"data.sim.{k}={json.dumps(v).replace(' ', '')}" for k, v in TINY.items()
           if k not in ("cell", "defects")]
    cfg = compose_config([
        "+experiment=active_survey", *sim, "+data.sim.cell.offsamples=0", f"paths.root_dir={tmp_path}",
        f"paths.data_dir={dataset}", f"paths.output_dir={tmp_path}/run", "survey.objects_per_category=1",
        "survey.env.criteria.well_lit_pixels=30", "survey.env.criteria.hidden_pixels=5",
    ])
    assert cfg.task == "active_survey" and cfg.survey.out_dir == f"{tmp_path}/outputs/reference/active_survey"
    payload = active_survey(cfg)
    assert payload["objects"] == 1 and payload["scope"] == "the first 1 NG objects per class"
    assert (tmp_path / "outputs" / "reference" / "active_survey" / "survey.json").is_file()
