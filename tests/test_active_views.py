"""Decisions split by the deciding view: a capture view of the data set or a view between them (no training image)."""

from __future__ import annotations

from pico_lab.active.loop import CaseResult, StepRecord
from pico_lab.active.poses import Pose
from pico_lab.reports.active_report import _view_rows


def _result(case: str, label: int, angles: list[float], decided: int, decision: int) -> CaseResult:
    steps = [StepRecord(Pose(a).to_dict(), 0.0, 0.0) for a in angles]
    return CaseResult(case, "sim_arm", "evidence_seeking", "Cube", label, "hidden", steps=steps,
                      decisions=[0, decision], decided_at=[0, decided])


def test_accuracy_is_split_by_whether_training_images_show_the_deciding_view() -> None:
    trained = {"0": True, "30": False, "60": True}
    results = {"sim_arm": {"evidence_seeking": [
        _result("a", 1, [0.0, 30.0], 1, 1),   # decided at 30 (between views): right
        _result("b", 1, [0.0, 30.0], 1, 0),   # decided at 30: wrong
        _result("c", 0, [60.0], 0, 0),        # decided at its start, a capture view: right
    ]}}
    table = _view_rows(results, {"sim_arm": trained}, max_moves=1).set_index("Deciding view")
    assert table.loc["in-between view", "n"] == 2 and table.loc["capture view", "n"] == 1
    assert table.loc["in-between view", "Acc@1 % [95% CI]"].startswith("50.0")
    assert table.loc["capture view", "Acc@1 % [95% CI]"].startswith("100.0")
    assert _view_rows(results, {}, max_moves=1).empty  # an environment without the split: no rows
