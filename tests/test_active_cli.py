"""``python -m pico_lab +experiment=active`` end to end on a tiny PiCo-Sim set (real MuJoCo, Lightning).

One run trains the (toy) default first, generates 2 hard cases and 4 normal calibration cases per
environment, runs all seven policies on ``sim_arm`` and ``replay`` and writes the tables, both figures
and the strips.
"""

from __future__ import annotations

import json

import pytest

TINY = [
    "+experiment=active",
    "model=toy",
    "data.image_size=64",
    "data.mask_size=64",
    "data.sim.categories=[Cube]",
    "data.sim.good_objects=5",
    "data.sim.ng_objects=2",
    "data.sim.views=[0,120,240]",
    "data.sim.illuminations=[I04,I07]",
    "data.sim.shadow_size=256",
    "+data.sim.cell.offsamples=0",
    "data.render_processes=1",
    "data.num_workers=0",
    "data.batch_size=8",
    "trainer.max_steps=10",
    "trainer.limit_test_batches=2",
    "trainer.precision=32-true",
    "logger=none",
    "callbacks.evaluator.pixel=false",
    "callbacks.evaluator.bootstrap_samples=0",
    "callbacks.evaluator.figures=false",
    "active.num_cases=2",
    "active.calibration.num_cases=4",
    "active.strip_cases=1",
]
POLICIES = ["passive", "paper", "paper_map", "evidence_seeking", "random", "coverage", "oracle"]


def replay_passive_only(root, ckpt, name: str, *extra: str):
    """``+experiment=active`` with ``ckpt`` on the replay env, passive policy only, into outputs/<name>."""
    from conftest import run_cli

    return run_cli(
        *TINY,
        f"ckpt={ckpt}",
        "~active.envs.sim_arm",
        *[f"~active.policies.{policy}" for policy in POLICIES if policy != "passive"],
        *extra,
        f"paths.root_dir={root}",
        f"hydra.run.dir=${{paths.outputs_dir}}/{name}",
        timeout=300,
    )


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from conftest import run_cli

    root = tmp_path_factory.mktemp("active")
    result = run_cli(*TINY, f"paths.root_dir={root}", timeout=600)
    assert result.returncode == 0, result.stderr[-4000:]
    (out,) = sorted((root / "outputs" / "runs" / "active").iterdir())
    return root, out, result


@pytest.mark.slow
def test_one_command_writes_the_table_both_figures_and_strips(run):
    _, out, result = run
    for name in (
        "active.md",
        "active.csv",
        "active.tex",
        "active_tests.md",
        "active_kinds.md",
        "active_views.md",
        "fig6a_uncertainty.png",
        "fig6b_accuracy.png",
        "calibration.json",
        "cases_sim_arm.json",
        "cases_replay.json",
        "calibration_cases_sim_arm.json",
        "calibration_cases_replay.json",
    ):
        assert (out / name).is_file(), name
    for env in ("sim_arm", "replay"):
        for policy in POLICIES:
            assert (out / "strips" / env / policy / f"{env}-0000.png").is_file(), (env, policy)
    table = (out / "active.md").read_text()
    assert "oracle (upper bound)" in table and "Acc@3 % [95% CI]" in table
    metrics = json.loads((out / "metrics.json").read_text())
    assert len(metrics["rows"]) == 2 * len(POLICIES)
    assert {(r["policy"], r["protocol"], r["uncertainty"]) for r in metrics["rows"] if r["env"] == "sim_arm"} >= {
        ("paper", "paper", "eq7"), ("paper_map", "paper", "map"), ("evidence_seeking", "evidence", "map")}
    assert metrics["run"]["commit"] and metrics["run"]["wall_seconds"] > 0
    # capture views 0/120/240 are trained poses, the interpolated 60/180/300 are not; replay shows only trained ones
    assert set(metrics["trained_poses"]["sim_arm"].values()) == {True, False}
    assert all(metrics["trained_poses"]["replay"].values())
    sim_arm_views = {r["Deciding view"] for r in metrics["views"] if r["Env"] == "sim_arm"}
    assert sim_arm_views == {"capture view", "in-between view"}
    assert "no ckpt given" in result.stdout  # the default model was trained first


@pytest.mark.slow
def test_cases_come_first_and_thresholds_from_normal_calibration_trajectories(run):
    _, out, _ = run
    ckpt = out / "train" / "checkpoints" / "last.ckpt"
    assert ckpt.is_file()
    for env in ("sim_arm", "replay"):
        payload = json.loads((out / f"cases_{env}.json").read_text())
        assert [c["label"] for c in payload["cases"]] == [1, 0]
        assert payload["settings"]["seed"] == 0 and payload["settings_hash"]
        assert (out / f"cases_{env}.json").stat().st_mtime < ckpt.stat().st_mtime  # fixed before the model existed
    calibration = json.loads((out / "calibration.json").read_text())
    for env in ("sim_arm", "replay"):
        cal = calibration[env]
        assert set(cal["tau"]) == {"eq7", "map"} and cal["cases"] > 0 and cal["false_positive_rate"] == 0.05
        assert set(cal["thresholds"]) == set(POLICIES) and all(len(t) == 4 for t in cal["thresholds"].values())
        reference = cal["score_reference"]  # scores on one scale per class and light (4 starts: all pooled)
        assert reference["by"] == ["category", "rig"] and reference["cells"]["all"][""][2] == cal["cases"]
        cases = json.loads((out / f"calibration_cases_{env}.json").read_text())["cases"]
        test = {(c["category"], c["object"], c["recipe"].get("seed")) for c in
                json.loads((out / f"cases_{env}.json").read_text())["cases"]}
        assert all(c["label"] == 0 for c in cases)
        assert not {(c["category"], c["object"], c["recipe"].get("seed")) for c in cases} & test
    assert set(calibration["sim_arm"]["rigs"]) <= {"I04", "I07"}  # the hard-case rigs (the default)


@pytest.mark.slow
def test_every_episode_records_poses_uncertainty_scores_and_decisions(run):
    _, out, _ = run
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert len(records) == 2 * len(POLICIES) * 2
    for record in records:
        assert record["failure"] is None and record["kind"] in {"hidden", "washed_out", "nuisance"}
        assert len(record["decisions"]) == 4 and len(record["statistics"]) == 4
        keys = {"pose", "uncertainty", "score", "uncertainties", "coverage"}
        assert all(set(step) >= keys for step in record["steps"])
        assert record["correct"][-1] == int(record["decisions"][-1] == record["label"])
        if record["env"] == "sim_arm":
            for step in record["steps"][1:]:
                assert step["move"]["settle_seconds"] > 0 and step["move"]["orientation_error_deg"] < 1.0
        if record["policy"] == "passive":
            assert record["moves"] == 0
        if record["policy"] != "oracle":
            assert record["peeks"] == 0


@pytest.mark.slow
def test_a_checkpoint_that_does_not_match_the_model_config_is_a_clear_error(run):
    from conftest import run_cli

    root, out, _ = run
    ckpt = out / "train" / "checkpoints" / "last.ckpt"
    args = [a for a in TINY if a != "model=toy"]
    result = run_cli(*args, "model=pico", f"ckpt={ckpt}", f"paths.root_dir={root}", timeout=300)
    assert result.returncode != 0
    assert "holds a model built from" in result.stdout + result.stderr


@pytest.mark.slow
def test_an_env_short_of_cases_runs_fewer_one_with_none_is_recorded_and_the_run_goes_on(run):
    """replay asked for more hard cases than the tiny test split holds runs the balanced part of them;
    an env that can make none (no normal view is hard under these criteria) is recorded as not run;
    a passive baseline row comes from another checkpoint (``+active.passive_models.NAME=PATH``)."""
    root, out, _ = run
    ckpt = out / "train" / "checkpoints" / "last.ckpt"
    result = replay_passive_only(
        root, ckpt, "short",
        "+env@active.envs.strict=replay",
        "+active.envs.strict.criteria.object_glare_fraction=2.0",
        "+active.envs.strict.criteria.object_shadow_fraction=2.0",
        "active.num_cases=40",
        f"+active.passive_models.other={ckpt}",
    )
    assert result.returncode == 0, result.stderr[-4000:]
    short = root / "outputs" / "short"
    metrics = json.loads((short / "metrics.json").read_text())
    replay, strict = metrics["envs"]["replay"], metrics["envs"]["strict"]
    assert replay["requested"] == 40 and 2 <= replay["cases"] < 40 and replay["cases"] % 2 == 0
    assert replay["short"].startswith(f"{replay['cases']} of 40 requested cases")
    assert "hard cases were found" in replay["short"]
    assert strict["cases"] == 0 and "0 of 40 requested cases" in strict["failure"]
    assert {row["env"] for row in metrics["rows"]} == {"replay"}
    assert [row["policy"] for row in metrics["rows"]] == ["passive", "passive (other)"]
    assert all(row["n"] == replay["cases"] for row in metrics["rows"])
    table, record = (short / "active.md").read_text(), (short / "run.md").read_text()
    for text in (table, record):
        assert f"replay: {replay['short']}" in text and "strict: not run: 0 of 40 requested cases" in text
    assert f"- commit (at the start): {metrics['run']['commit']}" in record and "- wall time: " in record
    assert not (short / "cases_strict.json").exists()


@pytest.mark.slow
def test_patchcore_is_a_passive_row_and_a_detector_of_the_loop(run):
    """A PatchCore checkpoint (per-class banks: the loop passes each case's class) decides a passive row."""
    from conftest import run_cli

    root, out, _ = run
    data = [a for a in TINY if a.startswith(("data.", "+data.", "trainer.", "callbacks.", "logger"))]
    fit = run_cli("model=patchcore", "model.input_size=56", *data, f"paths.root_dir={root}",
                  "hydra.run.dir=${paths.outputs_dir}/patchcore", timeout=300)
    assert fit.returncode == 0, fit.stderr[-4000:]
    patchcore = root / "outputs" / "patchcore" / "checkpoints" / "last.ckpt"
    ckpt = out / "train" / "checkpoints" / "last.ckpt"
    result = replay_passive_only(root, ckpt, "with_patchcore", f"+active.passive_models.patchcore={patchcore}")
    assert result.returncode == 0, result.stderr[-4000:]
    metrics = json.loads((root / "outputs" / "with_patchcore" / "metrics.json").read_text())
    rows = {row["policy"]: row for row in metrics["rows"]}
    assert "passive (patchcore)" in rows and rows["passive (patchcore)"]["n"] == rows["passive"]["n"] > 0
