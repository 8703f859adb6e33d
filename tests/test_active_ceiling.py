"""The pre-scan ceiling: findable / clearable / efficiency, violations, and the score oracle as an upper bound.

The hand-made record set fixes every count by hand. The tiny run is the active task's own calibration and loop
(:func:`pico_lab.active.experiment.calibrate_and_run`) on the ``replay`` environment over a small M2AD-layout set
(the striped plates of ``test_active_loop``), scored by a deterministic image function in place of a trained model,
so it needs no training.
"""

from __future__ import annotations

import json
import math
import zlib
from pathlib import Path

import numpy as np
import pytest
from omegaconf import open_dict

from pico_lab.active.calibration import normal_threshold
from pico_lab.active.ceiling import CeilingSettings, env_ceiling, violations
from pico_lab.active.loop import CaseResult, StepRecord
from pico_lab.active.poses import Pose
from pico_lab.active.prescan import CasePrescan, PoseScore
from pico_lab.active.scorer import Scored

REPO = Path(__file__).resolve().parents[1]

# ------------------------------------------------------------------ hand-made records

THRESHOLDS = [2.0, 2.0, 2.0, 2.0]


def _scan(case_id: str, label: int, start: float, others: list[float]) -> CasePrescan:
    return CasePrescan(
        case_id, "replay", label, "Plate", "I02", "hidden" if label else "nuisance", "scratch" if label else "good",
        PoseScore(Pose(0).to_dict(), start, start),
        [PoseScore(Pose(60 * (k + 1)).to_dict(), s, s) for k, s in enumerate(others)],
    )


def _result(case_id: str, label: int, scores: list[float], decisions: list[int], policy: str = "evidence_seeking",
            protocol: str = "evidence") -> CaseResult:
    steps = [StepRecord(Pose(60 * k).to_dict(), 0.0, s) for k, s in enumerate(scores)]
    return CaseResult(case_id, "replay", policy, "Plate", label, "test", "hidden" if label else "nuisance", protocol,
                      steps=steps, decisions=decisions, statistics=[max(scores)] * 4, decided_at=[0] * 4,
                      defect_type="scratch" if label else "good")


SCANS = {s.case_id: s for s in (
    _scan("a", 1, 0.5, [3.0, 0.2]),  # findable with a move (3.0 > 2), found
    _scan("b", 1, 0.2, [2.5]),  # findable with a move, missed
    _scan("c", 1, 0.1, [0.5]),  # never findable
    _scan("d", 1, 2.5, [0.1]),  # findable at the start, found
    _scan("e", 0, 0.1, [3.0]),  # clearable under both protocols, cleared
    _scan("f", 0, 2.5, [0.1]),  # clearable only by a rule that decides at one view (the lowest is 0.1)
)}


def _records(policy: str = "evidence_seeking", protocol: str = "evidence") -> list[CaseResult]:
    return [
        _result("a", 1, [0.5, 3.0], [0, 1, 1, 1], policy, protocol),
        _result("b", 1, [0.2], [0, 0, 0, 0], policy, protocol),
        _result("c", 1, [0.1, 0.5], [0, 0, 0, 0], policy, protocol),
        _result("d", 1, [2.5], [1, 1, 1, 1], policy, protocol),
        _result("e", 0, [0.1], [0, 0, 0, 0], policy, protocol),
        _result("f", 0, [2.5], [1, 1, 1, 1], policy, protocol),
    ]


def test_efficiency_is_found_over_findable_on_a_hand_made_record_set():
    calibration = {"thresholds": {"evidence_seeking": THRESHOLDS, "paper": THRESHOLDS}, "false_positive_rate": 0.05}
    by_policy = {"evidence_seeking": _records(), "paper": _records("paper", "paper")}
    ceiling = env_ceiling("replay", by_policy, calibration, SCANS, 3)
    evidence, paper = ceiling.policies["evidence_seeking"], ceiling.policies["paper"]
    start, full = evidence.at(0), evidence.at(3)
    assert (start.findable, start.found, start.efficiency) == (1, 1, 1.0)  # d alone, from its start
    assert (full.findable, full.found) == (3, 2) and full.efficiency == pytest.approx(2 / 3)  # a, b, d; b missed
    assert (full.tpr, full.tnr, full.accuracy) == (0.5, 0.5, 0.5)
    assert (full.clearable, full.cleared) == (1, 1)  # evidence: only e's start is at or below the threshold
    assert (paper.at(3).clearable, paper.at(3).cleared) == (2, 1)  # one view decides: f's lowest (0.1) could clear
    assert (paper.at(0).clearable, paper.at(0).cleared) == (1, 1)  # without a move only the start is reachable
    assert (full.nuisance, full.nuisance_false_positives, full.fpr_nuisance, full.fpr_calibration) == (2, 1, 0.5, 0.05)
    assert not evidence.violations and not ceiling.invalid  # every visited score lies within its pre-scan
    row = evidence.to_dict()
    for key in ("accuracy", "tpr", "tnr", "findable", "efficiency", "clearable", "mcnemar_p"):
        assert key in row
    assert [g.group for g in ceiling.per_defect_type if g.policy == "paper"] == ["good", "scratch"]
    scratch = next(g for g in ceiling.per_defect_type if g.policy == "paper" and g.group == "scratch")
    assert (scratch.budgets[3].findable, scratch.budgets[3].found, scratch.budgets[3].n) == (3, 2, 4)


def test_an_injected_view_above_the_prescan_maximum_is_a_violation_and_invalidates_the_run():
    records = _records()
    records[2].steps[1] = StepRecord(Pose(60).to_dict(), 0.0, 0.9)  # c's pre-scan maximum is 0.5
    found = violations(records, SCANS, 1e-4)
    assert [(v.case_id, v.step, v.side, v.bound) for v in found] == [("c", 1, "above_max", 0.5)]
    calibration = {"thresholds": {"evidence_seeking": THRESHOLDS}, "false_positive_rate": 0.05}
    ceiling = env_ceiling("replay", {"evidence_seeking": records}, calibration, SCANS, 3)
    assert (ceiling.defective_with_violation, ceiling.defective, ceiling.violation_rate) == (1, 4, 0.25)
    assert ceiling.invalid  # 25 % of the defective cases > 2 %
    lenient = env_ceiling("replay", {"evidence_seeking": records}, calibration, SCANS, 3,
                          CeilingSettings(max_violation_rate=0.5))
    assert not lenient.invalid and lenient.defective_with_violation == 1
    within = violations(records, SCANS, 0.5)  # within the tolerance: no violation
    assert within == []


def test_ceiling_settings_name_the_bad_key():
    with pytest.raises(ValueError, match="active.ceiling: unknown key"):
        CeilingSettings.from_dict({"tolerence": 1.0})
    with pytest.raises(ValueError, match="max_violation_rate"):
        CeilingSettings.from_dict({"max_violation_rate": 2.0})


def test_a_prescan_record_reads_back():
    scan = _scan("x", 1, 0.5, [3.0])
    scan.poses.append(PoseScore(Pose(300).to_dict(), reached=False, reason="unreachable"))
    back = CasePrescan.from_dict(json.loads(json.dumps(scan.to_dict())))
    assert back.highest(3) == 3.0 and back.lowest(3) == 0.5 and back.highest(0) == 0.5
    assert math.isnan(back.poses[-1].score) and not back.poses[-1].reached
    assert back.score_at(Pose(60)) == 3.0 and math.isnan(back.score_at(Pose(300)))


# ------------------------------------------------------------------ a tiny run on replay


class ImageScorer:
    """A deterministic stand-in for a trained model: the score grows with very dark pixels (the plates' defect is
    a near-black square), plus a hash of the image so that every view scores differently."""

    reduction = "top"

    def __init__(self) -> None:
        self.calls = 0

    def __call__(self, image, category=None, foreground=None) -> Scored:
        self.calls += 1
        dark = float((image.max(axis=2) < 15).mean())
        noise = zlib.crc32(image.tobytes()) / 2**32
        u = zlib.crc32(image[::2].tobytes()) / 2**32
        return Scored({"eq7": u, "map_mean": u, "map_top": 1 - u, "map": u}, 100 * dark + noise,
                      np.zeros((8, 8), np.float32))


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    from hydra.utils import instantiate
    from test_active_loop import SIZE, _write

    from pico_lab.active.env import EnvContext
    from pico_lab.active.experiment import calibrate_and_run, instantiate_plugins
    from pico_lab.active.runner import prepare_cases
    from pico_lab.configs import compose_config
    from pico_lab.data.m2ad import official_split
    from pico_lab.reports.active_report import write_report
    from plugins.envs.replay import ReplayEnv

    root = tmp_path_factory.mktemp("ceiling")
    data = root / "data"
    names = [f"{i:03d}" for i in range(16)]
    train_names, _ = official_split(names)
    for i, name in enumerate(names):
        _write(data, "Good", name, i, glare=name not in train_names)
    for i in range(6):
        _write(data, "NG", f"{100 + i:03d}", 100 + i, glare=True)
    cfg = compose_config(["+experiment=active", "data=m2ad", f"data.root={data}", f"data.image_size={SIZE}",
                          "data.val_fraction=0.3", f"paths.root_dir={root}"])
    with open_dict(cfg):
        del cfg["hydra"]
    datamodule = instantiate(cfg.data, _convert_="all")
    datamodule.setup("validate")
    env = ReplayEnv(illuminations=["I02"], criteria={"visible_pixels": 30, "hidden_pixels": 10})
    env.setup(EnvContext(data=dict(cfg.data), validation=list(datamodule.val_records)))
    cases, _ = prepare_cases(env, 12, 0, None)
    calibration_cases, _ = env.calibration_cases(200, 1, None)
    settings = cfg.active
    policies = instantiate_plugins(settings.policies, "policy")
    scorer = ImageScorer()
    out = root / "run"
    out.mkdir()
    run = calibrate_and_run(
        env, policies, scorer, {}, calibration_cases, cases, settings, cfg, out / "results.jsonl",
        out / "prescan.jsonl",
    )
    calibration, results, extra, prescans = run.calibration, run.results, run.passive_outcomes, run.prescans
    metrics = write_report(out, {"replay": results}, {"replay": extra}, {"replay": calibration.to_dict()}, 3, 0,
                           prescans={"replay": prescans})
    return {"out": out, "metrics": metrics, "calibration": calibration, "results": results, "prescans": prescans,
            "cases": cases, "calibration_cases": calibration_cases, "scorer": scorer}


def test_the_score_oracle_bounds_every_policy_threshold_and_tpr_on_a_tiny_run(tiny_run):
    thresholds = tiny_run["calibration"].thresholds
    policies = tiny_run["metrics"]["ceiling"]["replay"]["policies"]
    assert len(tiny_run["cases"]) >= 8 and set(policies) >= {"passive", "paper", "random", "coverage", "oracle"}
    oracle = thresholds["oracle"]
    lowest = [tiny_run["prescans"][c.case_id].lowest(1) for c in tiny_run["calibration_cases"]]
    for k in (1, 2, 3):  # the 95 % quantile of the lowest reachable score over the calibration normals
        assert oracle[k] == pytest.approx(normal_threshold(lowest, 0.05))
    for name, row in policies.items():
        assert policies["oracle"]["upper_bound"] and row["protocol"] in ("paper", "evidence", "oracle")
        for k in range(4):
            assert oracle[k] <= thresholds[name][k] + 1e-9, (name, k)
            assert policies["oracle"]["budgets"][k]["tpr"] >= row["budgets"][k]["tpr"], (name, k)
    assert policies["oracle"]["budgets"][3]["efficiency"] == 1.0  # it finds every case it can find
    assert policies["oracle"]["tpr"] > policies["passive"]["tpr"]  # the hidden defects show from another view


def test_replay_has_no_violations_and_the_metrics_hold_the_ceiling(tiny_run):
    metrics, out = tiny_run["metrics"], tiny_run["out"]
    ceiling = metrics["ceiling"]["replay"]
    assert ceiling["violations"] == [] and ceiling["defective_with_violation"] == 0 and not metrics["invalid"]
    assert ceiling["prescanned"] == len(tiny_run["cases"])
    for name, row in ceiling["policies"].items():
        for key in ("accuracy", "tpr", "tnr", "findable", "efficiency", "clearable"):
            assert key in row, (name, key)
        others = {"passive", "random", "coverage"} - {name}
        assert set(row["mcnemar_p"]) == others and all(0.0 <= p <= 1.0 for p in row["mcnemar_p"].values())
    for name in ("active_ceiling.md", "active_ceiling_kinds.md", "active_defect_types.md"):
        assert (out / name).is_file(), name
    kinds = {g["group"] for g in ceiling["per_kind"]}
    assert kinds == {c.kind for c in tiny_run["cases"]}
    assert {g["group"] for g in ceiling["per_defect_type"]} == {"unknown"}  # these cases record no defect type
    scans = [json.loads(line) for line in (out / "prescan.jsonl").read_text().splitlines()]
    per_case = {s["case_id"]: s["images"] for s in scans}
    assert len(scans) == len(tiny_run["cases"]) + len(tiny_run["calibration_cases"])
    assert all(n == 6 for n in per_case.values())  # one score per candidate pose (six recorded views)


def test_an_injected_view_in_a_tiny_run_is_counted_and_logged(tiny_run, tmp_path, capsys):
    from pico_lab.reports.active_report import write_ceiling_tables

    results = {name: list(cases) for name, cases in tiny_run["results"].items()}
    defective = next(r for r in results["random"] if r.label)
    top = tiny_run["prescans"][defective.case_id].highest(3)
    injected = CaseResult(**{**defective.__dict__, "steps": [
        *defective.steps[:-1], StepRecord(defective.steps[-1].pose, 0.0, top + 1.0)]})
    results["random"] = [injected if r is defective else r for r in results["random"]]
    found, _ = write_ceiling_tables(tmp_path, {"replay": results}, {"replay": tiny_run["calibration"].to_dict()},
                                    {"replay": tiny_run["prescans"]}, 3)
    ceiling = found["replay"]
    assert [(v.policy, v.case_id, v.side) for v in ceiling.violations()] == [("random", defective.case_id, "above_max")]
    assert ceiling.defective_with_violation == 1 and ceiling.invalid  # 1 of 6 defective cases > 2 %
    assert "INVALID RUN: replay: 1 of" in capsys.readouterr().out


def test_the_score_oracle_refuses_another_protocol():
    from plugins.policies.oracle import OraclePolicy

    assert OraclePolicy().protocol == "oracle" and OraclePolicy.peeks and OraclePolicy.upper_bound
    with pytest.raises(ValueError, match="policy.protocol='evidence'"):
        OraclePolicy(protocol="evidence")


def test_a_committed_run_without_a_prescan_still_gives_its_ceiling_table(tmp_path):
    """Runs made before the pre-scan have no ``prescan.jsonl``: accuracy, TPR, TNR and the McNemar p-values come
    from their records alone, the pre-scan columns stay empty and nothing is flagged."""
    from conftest import REPO

    from pico_lab.active.records import read_prescans, read_results
    from pico_lab.reports.active_report import write_ceiling_tables

    run = REPO / "outputs" / "reference" / "active" / "pico_seed2"
    if not run.is_dir():
        pytest.skip("no committed active run")
    results = read_results(run)
    calibrations = json.loads((run / "calibration.json").read_text())
    assert read_prescans(run) == {}
    found, written = write_ceiling_tables(tmp_path, results, calibrations, read_prescans(run), 3)
    row = found["sim_arm"].policies["evidence_seeking"]
    assert row.at(3).findable is None and row.at(3).efficiency is None and math.isfinite(row.at(3).tpr)
    assert set(row.mcnemar_p) == {"passive", "random", "coverage"} and not found["sim_arm"].invalid
    assert (tmp_path / "active_ceiling.md").is_file() and all(r.defect_type == "unknown"
                                                               for r in results["sim_arm"]["passive"])
    assert found["sim_arm"].policies["oracle"].upper_bound  # the former pixel oracle's rows are read as recorded


@pytest.mark.parametrize("run", sorted(p.name for p in (REPO / "outputs" / "reference" / "active").glob("cell_*")))
def test_the_score_oracle_bounds_every_policy_in_the_committed_runs(run):
    """On each committed run of the new design: the oracle's threshold is at or below every policy's at every move
    budget, its TPR at or above theirs, the run valid, its metrics.json holding what the results page reads."""
    metrics = json.loads((REPO / "outputs" / "reference" / "active" / run / "metrics.json").read_text())
    assert not metrics["invalid"], run
    for env, ceiling in metrics["ceiling"].items():
        thresholds, policies = metrics["calibration"][env]["thresholds"], ceiling["policies"]
        assert policies["oracle"]["upper_bound"] and ceiling["violation_rate"] <= ceiling["max_violation_rate"]
        for name, row in policies.items():
            for key in ("accuracy", "tpr", "tnr", "findable", "efficiency", "clearable"):
                assert key in row, (run, name, key)
            for k, budget in enumerate(row["budgets"]):
                assert thresholds["oracle"][k] <= thresholds[name][k] + 1e-9, (run, env, name, k)
                assert policies["oracle"]["budgets"][k]["tpr"] >= budget["tpr"], (run, env, name, k)
