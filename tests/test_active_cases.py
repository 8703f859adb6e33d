"""Case sets the generator cannot fill, and the commit an active run records (no model, no simulator)."""

from __future__ import annotations

import subprocess

import pytest

from pico_lab.active.cases import Case
from pico_lab.active.env import ActiveEnv, EnvError, TooFewCases
from pico_lab.active.poses import Pose
from pico_lab.active.runner import prepare_cases


class _Source(ActiveEnv):
    """A generator that finds ``available[label]`` hard cases at most, in a fixed order (like the real ones)."""

    name = "few"

    def __init__(self, defective: int, normal: int) -> None:
        super().__init__()
        self.available = {1: defective, 0: normal}
        self.calls = 0

    def setup(self, context) -> None:
        pass

    def settings(self) -> dict:
        return {"env": self.name, "available": self.available}

    def generate_cases(self, num_cases: int, seed: int):
        from pico_lab.active.cases import interleave

        self.calls += 1
        wanted = {1: num_cases // 2, 0: num_cases - num_cases // 2}
        found = {
            label: [
                Case("", self.name, "Plate", f"{label}/{k}", label, Pose(30.0 * k), "I01", "test")
                for k in range(min(wanted[label], self.available[label]))
            ]
            for label in (1, 0)
        }
        stats = {"surveyed": sum(map(len, found.values()))}
        if any(len(found[k]) < wanted[k] for k in wanted):
            raise TooFewCases(f"few: only {len(found[1])} / {len(found[0])}", found, wanted, stats)
        return interleave(found, self.name), stats

    def candidates(self):
        return []

    def _reset(self, case):
        pass

    def _capture(self):
        raise NotImplementedError

    def _capture_at(self, pose):
        raise NotImplementedError

    def _move(self, pose):
        raise NotImplementedError


def test_too_few_cases_runs_the_balanced_part_and_says_so(tmp_path):
    env = _Source(defective=47, normal=19)
    cases, payload = prepare_cases(env, 100, 0, tmp_path)
    assert [c.label for c in cases] == [1, 0] * 19
    assert [c.case_id for c in cases[:2]] == ["few-0000", "few-0001"]
    short = payload["generator_stats"]["short"]
    assert short == (
        "38 of 100 requested cases (19 defective + 19 normal): only 19 normal hard cases were found "
        "(47 defective / 19 normal; 50 / 50 wanted)"
    )
    assert payload["num_cases"] == 38 and payload["settings"]["num_cases"] == 100
    # the same as asking for 38 in the first place (generators find cases in a fixed order)
    exact, exact_payload = prepare_cases(_Source(47, 19), 38, 0, None)
    assert [c.to_dict() for c in exact] == [c.to_dict() for c in cases]
    assert "short" not in exact_payload["generator_stats"]
    # cached like a full set: the next run reads the same cases and the same note without generating
    again, again_payload = prepare_cases(env, 100, 0, tmp_path)
    assert env.calls == 1 and [c.to_dict() for c in again] == [c.to_dict() for c in cases]
    assert again_payload["generator_stats"]["short"] == short


def test_the_note_names_the_label_that_limits_the_cases():
    _, payload = prepare_cases(_Source(2, 9), 10, 0, None)
    assert payload["generator_stats"]["short"] == (
        "4 of 10 requested cases (2 defective + 2 normal): only 2 defective hard cases were found "
        "(2 defective / 5 normal; 5 / 5 wanted)"
    )
    _, payload = prepare_cases(_Source(3, 3), 10, 0, None)
    assert "only 3 defective and 3 normal hard cases were found" in payload["generator_stats"]["short"]


def test_no_case_at_all_is_an_env_error_with_the_counts(tmp_path):
    with pytest.raises(EnvError, match=r"0 of 6 requested cases .*only 0 normal hard cases were found"):
        prepare_cases(_Source(3, 0), 6, 0, tmp_path)
    with pytest.raises(EnvError, match="0 of 6 requested"):  # also when read back from the cache
        prepare_cases(_Source(3, 0), 6, 0, tmp_path)


def test_the_recorded_commit_is_the_code_repository_and_says_when_it_is_dirty(tmp_path, monkeypatch):
    from pico_lab.active.experiment import git_commit

    def git(*args):
        return subprocess.run(
            ["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=tmp_path, check=True,
            capture_output=True, text=True,
        ).stdout.strip()

    git("init", "-q")
    (tmp_path / "code.py").write_text("x = 1\n")
    (tmp_path / "outputs").mkdir()
    (tmp_path / "outputs" / "table.md").write_text("old\n")
    git("add", "code.py", "outputs/table.md")
    git("commit", "-q", "-m", "one")
    head = git("rev-parse", "HEAD")
    monkeypatch.chdir(tmp_path.parent)  # the working directory does not matter
    assert git_commit(tmp_path) == (head, [])
    (tmp_path / "outputs" / "table.md").write_text("new\n")  # a run's outputs changed: still clean code
    (tmp_path / "outputs" / "new.png").write_text("")
    assert git_commit(tmp_path) == (head, [])
    (tmp_path / "code.py").write_text("x = 2\n")
    (tmp_path / "plugin.py").write_text("")
    commit, dirty = git_commit(tmp_path)
    assert commit == f"{head}-dirty" and sorted(d.split()[-1] for d in dirty) == ["code.py", "plugin.py"]


def test_hard_case_kinds_have_their_quotas_and_prefixes_stay_balanced():
    from pico_lab.active.cases import alternate_kinds, kind_of
    from pico_lab.active.hard_cases import kind_quotas, lacking_kinds

    assert kind_quotas(200) == {"hidden": 50, "washed_out": 50, "nuisance": 100}
    assert kind_quotas(2) == {"hidden": 1, "washed_out": 0, "nuisance": 1}
    assert lacking_kinds(kind_quotas(8), {"hidden": 2}, 1) == ("washed_out",)
    assert lacking_kinds(kind_quotas(8), {"hidden": 1}, 1) == ("washed_out", "hidden")
    assert lacking_kinds(kind_quotas(8), {"hidden": 2, "washed_out": 2}, 1) == ()
    assert [kind_of(1, r) for r in ("occluded", "glare", "shadow")] == ["hidden", "washed_out", "washed_out"]
    assert kind_of(0, "glare") == "nuisance"
    made = [Case(f"c{k}", "e", "Plate", f"NG/{k}", 1, Pose(0.0), "X01", "r", kind=kind)
            for k, kind in enumerate(["hidden"] * 3 + ["washed_out"] * 3)]
    assert [c.kind for c in alternate_kinds(made)] == ["hidden", "washed_out"] * 3


def test_the_defect_shadow_fraction_makes_a_washed_out_start():
    import numpy as np

    from pico_lab.active.hard_cases import HardCaseCriteria, defect_visible, hard_reason, view_stats

    criteria = HardCaseCriteria()
    rgb = np.full((32, 32, 3), 120, np.uint8)
    lit = rgb.copy()
    rgb[8:20, 8:20] = 10  # a cast shadow over the defect (a shadowless render shows it lit)
    defect = np.zeros((32, 32), bool)
    defect[10:18, 10:18] = True
    stats = view_stats(rgb, defect, np.ones((32, 32), bool), criteria, shadowless=lit)
    assert stats["defect_shadow"] == 1.0 and hard_reason(stats, 1, criteria) == "shadow"
    assert not defect_visible(stats, criteria)
    clear = view_stats(lit, defect, np.ones((32, 32), bool), criteria, shadowless=lit)
    assert clear["defect_shadow"] == 0.0 and hard_reason(clear, 1, criteria) is None
