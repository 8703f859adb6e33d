"""Where the active code lives: the task module only dispatches, environments are ``env`` plugins beside the
policies (listed by ``task=list``, committed configs naming their old module still build them), and both
environments end their hard-case search through the one :class:`~pico_lab.active.case_search.HardCaseSearch`."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from pico_lab import registry
from pico_lab.active.case_search import HardCaseSearch
from pico_lab.active.cases import Case
from pico_lab.active.env import TooFewCases
from pico_lab.active.hard_cases import HardCaseCriteria
from pico_lab.active.poses import Pose
from pico_lab.safe_config import MOVED_TARGETS, stored_config

REPO = Path(__file__).resolve().parent.parent


def test_the_task_module_only_dispatches_to_the_active_package():
    """Every function of ``pico_lab/tasks/active.py`` is a registered task whose body imports one function of
    ``pico_lab.active`` and returns its call: the orchestration lives in :mod:`pico_lab.active.experiment`."""
    module = ast.parse((REPO / "pico_lab" / "tasks" / "active.py").read_text())
    functions = [node for node in module.body if isinstance(node, ast.FunctionDef)]
    assert {f.name for f in functions} == {"active", "active_survey"}
    for function in functions:
        body = [s for s in function.body if not (isinstance(s, ast.Expr) and isinstance(s.value, ast.Constant))]
        assert [type(s) for s in body] == [ast.ImportFrom, ast.Return], function.name
        assert body[0].module.startswith("pico_lab.active."), function.name
        assert isinstance(body[1].value, ast.Call) and body[1].value.func.id == body[0].names[0].name


def test_environments_are_env_plugins_beside_the_policies_and_task_list_shows_them():
    from pico_lab.tasks.listing import list_plugins

    registry.discover()
    targets = {entry.name: entry.target for entry in registry.entries("env")}
    assert targets == {"sim_arm": "plugins.envs.sim_arm.SimArmEnv", "replay": "plugins.envs.replay.ReplayEnv"}
    rows = {(kind, name): files for kind, name, files in list_plugins()}
    assert rows[("env", "sim_arm")] == "env/sim_arm.yaml" and rows[("env", "replay")] == "env/replay.yaml"
    for name, target in targets.items():
        assert OmegaConf.load(REPO / "conf" / "env" / f"{name}.yaml")["_target_"] == target


def test_committed_active_configs_naming_the_old_env_modules_build_the_registered_plugins():
    """Runs recorded when the environments lived in ``pico_lab/active/`` pass the gate, renamed to the plugins."""
    registry.discover()
    plugins = {entry.obj for entry in registry.entries("env")}
    checked = 0
    for path in sorted((REPO / "outputs" / "reference").rglob(".hydra/config.yaml")):
        if "pico_lab.active.sim_arm" not in path.read_text():
            continue
        envs = OmegaConf.to_container(OmegaConf.load(path).active.envs, resolve=False)
        recorded = {name: spec["_target_"] for name, spec in envs.items()}
        plain = stored_config(envs, str(path), "active.envs")
        for name, spec in plain.items():
            assert spec["_target_"] == MOVED_TARGETS.get(recorded[name], recorded[name]), path
            assert registry.find_target(spec["_target_"]).obj in plugins, path
            checked += 1
    assert checked, "no committed active run names the old env modules: nothing was checked"


def _hidden() -> dict:
    """A defective object's per-pose statistics: hidden at 0, clearly visible at 30 (recorded-data rule)."""
    view = {"object_pixels": 900, "object_glare": 0.0, "object_shadow": 0.0}
    return {"0": {**view, "defect_pixels": 0, "defect_glare": 0.0, "defect_shadow": 0.0},
            "30": {**view, "defect_pixels": 80, "defect_glare": 0.0, "defect_shadow": 0.0}}


def _washed() -> dict:
    """A defective object's per-pose statistics: in view but under glare at 0, clearly visible at 30."""
    return {**_hidden(), "0": {**_hidden()["0"], "defect_pixels": 80, "defect_glare": 0.6}}


def _case(search: HardCaseSearch, label: int, per_pose: dict, status: str, k: int) -> Case | None:
    hard = search.pick(per_pose, label, np.random.default_rng(k), search.lacking(label), status)
    if hard is None:
        return None
    case = Case("", search.env, "Plate", f"{status}/{k:03d}", label, Pose(float(hard.pose_key)), "I02", hard.reason,
                hard.truth, {}, hard.kind)
    search.add(case)
    return case


def test_the_hard_case_search_counts_each_pick_and_ends_with_the_balanced_cases_or_too_few():
    criteria = HardCaseCriteria()
    glare = {"0": {"object_pixels": 900, "object_glare": 0.2, "object_shadow": 0.0},
             "30": {"object_pixels": 900, "object_glare": 0.0, "object_shadow": 0.0}}
    search = HardCaseSearch("replay", 4, criteria, ("placement_failed",))
    assert search.wanted == {1: 2, 0: 2} and list(search.stats) == [
        "surveyed", "no_hard_start", "not_solvable", "placement_failed", "reasons"]
    unsolvable = {"0": _hidden()["0"]}
    assert _case(search, 1, unsolvable, "NG", 0) is None and search.stats["not_solvable"] == 1
    assert _case(search, 0, {"30": glare["30"]}, "Good", 1) is None and search.stats["no_hard_start"] == 1
    hidden = _case(search, 1, _hidden(), "NG", 2)
    assert (hidden.reason, hidden.kind, hidden.truth["visible_poses"]) == ("occluded", "hidden", ["30"])
    assert hidden.truth["start"] == _hidden()["0"] and search.counts == {"hidden": 1}
    _case(search, 0, glare, "Good", 3)
    with pytest.raises(TooFewCases) as short:
        search.finish(lambda defective, normal, stats: f"only {defective} / {normal} ({stats['surveyed']})")
    assert str(short.value).startswith("only 1 / 1") and short.value.wanted == {1: 2, 0: 2}
    assert [len(short.value.found[k]) for k in (1, 0)] == [1, 1]
    assert short.value.stats["reasons"] == {"NG:occluded": 1, "Good:glare": 1}
    assert _case(search, 1, _hidden(), "NG", 4) is None  # hidden has its quota; a washed-out view is wanted
    assert _case(search, 1, _washed(), "NG", 5).kind == "washed_out"
    _case(search, 0, glare, "Good", 6)
    cases, stats = search.finish(lambda *_: "unused", types={"scratch": 2})
    assert [(c.case_id, c.label, c.kind) for c in cases] == [
        ("replay-0000", 1, "hidden"), ("replay-0001", 0, "nuisance"), ("replay-0002", 1, "washed_out"),
        ("replay-0003", 0, "nuisance")]
    assert stats["types"] == {"scratch": 2} and stats["seconds"] >= 0
    assert stats["kinds"] == {"hidden": 1, "nuisance": 2, "washed_out": 1}
