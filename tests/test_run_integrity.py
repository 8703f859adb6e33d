"""A run never mixes with another: it resumes only in its own folder and only with its own config, two runs never
share a folder, a sweep with a failed job says so, and a run that never started leaves nothing (pico_lab/runs.py)."""

from __future__ import annotations

import csv
import fcntl
import itertools
import shutil
from datetime import datetime
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from test_resume import KILLER, RUN, computed  # the fault-injection callback and the run it kills


def _kill_at(step: int) -> list[str]:
    return ["+callbacks.killer._target_=fault.KillAtStep", f"+callbacks.killer.step={step}"]


def _runs(root: Path) -> list[Path]:
    folder = root / "outputs" / "runs" / "smoke"
    return sorted(folder.iterdir()) if folder.is_dir() else []


def _step(run: Path) -> int:
    return torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["global_step"]


def _logged(run: Path) -> list[tuple[str, str]]:
    with (run / "logs" / "metrics.csv").open(newline="") as file:
        return [(row["step"], row["train/loss"]) for row in csv.DictReader(file) if row.get("train/loss")]


def _last_line(result) -> str:
    return result.stderr.strip().splitlines()[-1]


@pytest.fixture(scope="module")
def fault(tmp_path_factory) -> dict:
    """The environment that makes ``fault.KillAtStep`` importable in the CLI's subprocess."""
    folder = tmp_path_factory.mktemp("fault")
    (folder / "fault.py").write_text(KILLER)
    return {"PYTHONPATH": str(folder)}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The uninterrupted run."""
    from conftest import run_cli

    root = tmp_path_factory.mktemp("reference")
    result = run_cli(*RUN, f"paths.root_dir={root}")
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = _runs(root)
    return run


@pytest.fixture(scope="module")
def killed(tmp_path_factory, fault) -> Path:
    """The same run, SIGKILLed after step 12 (its last checkpoint: step 10)."""
    from conftest import run_cli

    root = tmp_path_factory.mktemp("killed")
    result = run_cli(*RUN, *_kill_at(12), f"paths.root_dir={root}", env=fault)
    assert result.returncode == -9, f"expected SIGKILL, got {result.returncode}: {result.stderr[-2000:]}"
    (run,) = _runs(root)
    assert _step(run) == 10
    return run


def _copy(run: Path, root: Path, name: str | None = None) -> Path:
    """A copy of ``run`` as a run of ``root`` (a test changes its copy, never the fixture's)."""
    copy = root / "outputs" / "runs" / "smoke" / (name or run.name)
    shutil.copytree(run, copy)
    return copy


def _set_recorded(run: Path, **values) -> None:
    for path in (run / ".hydra" / "config.yaml", run / ".hydra" / "as_run" / "config.yaml"):
        config = OmegaConf.load(path)
        config.merge_with(values)
        OmegaConf.save(config, path)


def test_runs_started_in_the_same_second_get_their_own_folders(monkeypatch):
    from hydra.core import utils

    from pico_lab.configs import compose_config

    ticks = itertools.count(1)

    class SameSecond(datetime):
        @classmethod
        def now(cls, tz=None):
            return datetime(2030, 1, 1, 12, 0, 0, next(ticks))  # each call a microsecond later, in one second

    monkeypatch.setattr(utils, "datetime", SameSecond)  # Hydra's ${now:} resolver reads this clock
    first, second = (str(compose_config(["+experiment=smoke"]).hydra.run.dir) for _ in range(2))
    assert first != second, "two runs started in the same second would write one folder"
    assert sorted([second, first]) == [first, second], "names sort by start time"


@pytest.mark.slow
def test_a_folder_in_use_is_refused_with_one_line_and_left_as_it_is(cli, tmp_path):
    held = tmp_path / "held"
    (held / ".hydra" / "as_run").mkdir(parents=True)
    for path in (held / ".hydra" / "config.yaml", held / ".hydra" / "as_run" / "config.yaml"):
        path.write_text("seed: 7\n")  # the holder's record
    with (held / ".hydra" / "run.lock").open("a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)  # the process that writes this folder
        result = cli("+experiment=smoke", f"hydra.run.dir={held}", f"paths.root_dir={tmp_path}")
    assert result.returncode == 1, result.stderr[-2000:]
    assert _last_line(result).startswith(f"error: {held} is in use by another process")
    assert "Traceback" not in result.stderr
    assert sorted(p.name for p in held.iterdir()) == [".hydra", "__main__.log"], "the refused run wrote into it"
    assert (held / ".hydra" / "config.yaml").read_text() == "seed: 7\n"


@pytest.mark.slow
def test_a_sweep_job_whose_folder_is_in_use_fails_and_the_sweep_exits_non_zero(cli, tmp_path):
    sweep, job = tmp_path / "sweep", "job"
    (sweep / job / ".hydra").mkdir(parents=True)
    with (sweep / job / ".hydra" / "run.lock").open("a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        result = cli("-m", "+experiment=smoke", f"hydra.sweep.dir={sweep}", f"hydra.sweep.subdir={job}",
                     f"paths.root_dir={tmp_path}")
    assert result.returncode == 1, result.stderr[-2000:]
    assert _last_line(result) == f"error: 1 of 1 sweep jobs failed; see {sweep / job} (in use by another process)"
    assert not (sweep / job / "error.txt").exists() and not (sweep / job / "checkpoints").exists()


@pytest.mark.slow
def test_a_plain_sweep_with_failed_jobs_exits_non_zero_after_all_ran(cli, tmp_path):
    sweep = tmp_path / "sweep"
    result = cli("-m", "+experiment=smoke", "model.width=abc,xyz", f"hydra.sweep.dir={sweep}",
                 f"paths.root_dir={tmp_path}")
    assert result.returncode == 1, result.stderr[-2000:]
    errors = [sweep / f"+experiment=smoke,model.width={w}" / "error.txt" for w in ("abc", "xyz")]
    assert all(e.is_file() for e in errors), "every job ran"
    assert _last_line(result) == f"error: 2 of 2 sweep jobs failed; see {errors[0]}, {errors[1]}"


def test_resume_candidate_is_the_newest_unfinished_run_of_an_equal_config(tmp_path):
    from pico_lab.errors import ConfigError
    from pico_lab.runs import resume_candidate

    def run(name: str, config: dict, finished: bool = False) -> Path:
        folder = tmp_path / name
        (folder / "checkpoints").mkdir(parents=True)
        (folder / "checkpoints" / "last.ckpt").write_bytes(b"")
        (folder / ".hydra").mkdir()
        OmegaConf.save(OmegaConf.create(config), folder / ".hydra" / "config.yaml")
        if finished:
            (folder / "metrics.json").write_text("{}")
        return folder

    wanted = {"seed": 0, "optimizer": {"lr": 0.01}, "paths": {"output_dir": "here"}, "resume": True}
    older = run("2030-01-01_00-00-00.000001", {**wanted, "paths": {"output_dir": "there"}, "resume": False,
                                               "callbacks": {"killer": {"step": 12}}})
    run("2030-01-01_00-00-00.000002", wanted, finished=True)  # a finished run is never resumed
    run("2030-01-01_00-00-00.000003", {**wanted, "seed": 1})  # newer, another config
    assert resume_candidate(tmp_path, wanted) == older
    with pytest.raises(ConfigError, match=r"differs in optimizer\.lr, seed: continue it as it was with resume="):
        resume_candidate(tmp_path, {**wanted, "optimizer": {"lr": 0.05}, "seed": 2})
    assert resume_candidate(tmp_path / "none", wanted) is None


@pytest.mark.slow
def test_resume_refuses_the_newest_unfinished_run_of_another_config(cli, tmp_path, killed):
    copy = _copy(killed, tmp_path)
    result = cli(*RUN, "seed=1", "optimizer.lr=0.05", "resume=true", f"paths.root_dir={tmp_path}")
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr[-2000:]
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: resume=true: no unfinished run in "), lines
    assert "differs in optimizer.lr, seed" in lines[0] and f"resume={copy}" in lines[0] and "resume=false" in lines[0]
    assert _runs(tmp_path) == [copy] and _step(copy) == 10, "nothing ran"


@pytest.mark.slow
def test_two_kills_in_a_row_resume_in_the_same_folder_to_the_uninterrupted_result(cli, tmp_path, reference, fault):
    # killed here, not copied: a checkpoint names its folder, and a moved run writes last-v1.ckpt beside last.ckpt
    first = cli(*RUN, *_kill_at(12), f"paths.root_dir={tmp_path}", env=fault)
    assert first.returncode == -9, f"expected SIGKILL, got {first.returncode}: {first.stderr[-2000:]}"
    (run,) = _runs(tmp_path)
    newer = _copy(run, tmp_path, "2999-01-01_00-00-00.000000")  # the newest unfinished run: another seed
    _set_recorded(newer, seed=4)
    again = cli(*RUN, "resume=true", *_kill_at(17), f"paths.root_dir={tmp_path}", env=fault)
    assert again.returncode == -9, f"expected SIGKILL, got {again.returncode}: {again.stderr[-2000:]}"
    assert _step(run) == 15 and _step(newer) == 10, "resumed in the run of this config, in its folder"
    resumed = cli(*RUN, "resume=true", f"paths.root_dir={tmp_path}")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert _runs(tmp_path) == [run, newer], "no new folder"
    assert computed(run) == computed(reference)
    assert _logged(run) == _logged(reference), "one training curve from step 0"
    assert [p.name for p in (run / "checkpoints").iterdir()] == ["last.ckpt"]
    assert not (newer / "metrics.json").exists()


@pytest.mark.slow
def test_resume_dir_continues_that_run_with_its_saved_config(cli, tmp_path, killed, reference, fault):
    run = _copy(killed, tmp_path)
    # its saved overrides (RUN, the killer at step 12) are not repeated; only the fault is moved out of the way
    result = cli(f"resume={run}", "callbacks.killer.step=1000", f"paths.root_dir={tmp_path}", env=fault)
    assert result.returncode == 0, result.stderr[-3000:]
    assert _runs(tmp_path) == [run]
    assert computed(run) == computed(reference)
    assert f"resume={run}" in (run / ".hydra" / "overrides.yaml").read_text()


@pytest.mark.slow
def test_resume_dir_refuses_overrides_that_change_its_config_and_finished_runs(cli, tmp_path, killed, reference):
    run = _copy(killed, tmp_path)
    result = cli(f"resume={run}", "seed=1", "trainer.max_epochs=3", f"paths.root_dir={tmp_path}")
    assert result.returncode == 1 and len(result.stderr.strip().splitlines()) == 1, result.stderr[-2000:]
    assert _last_line(result).startswith(f"error: resume={run}: seed=1 would change its saved config (seed;")
    assert _step(run) == 10 and not (run / "metrics.json").exists()
    finished = cli(f"resume={reference}")
    assert finished.returncode == 1
    assert _last_line(finished).startswith(f"error: resume={reference}: that run is finished")


@pytest.mark.slow
def test_a_sweep_job_folder_of_another_config_fails_with_error_txt_naming_the_keys(cli, tmp_path, killed):
    sweep = tmp_path / "sweep"
    job = sweep / "job"
    shutil.copytree(killed, job)  # a sweep job killed part-way; .hydra/as_run/ holds the config it started with
    recorded = (job / ".hydra" / "config.yaml").read_text()
    result = cli("-m", *RUN, "optimizer.lr=0.05", "resume=true", f"hydra.sweep.dir={sweep}", "hydra.sweep.subdir=job",
                 f"paths.root_dir={tmp_path}")
    assert result.returncode == 1, result.stderr[-2000:]
    error = (job / "error.txt").read_text()
    assert error.startswith("RunChanged: ") and "(optimizer.lr differ;" in error
    assert _last_line(result) == f"error: 1 of 1 sweep jobs failed; see {job / 'error.txt'}"
    assert (job / ".hydra" / "config.yaml").read_text() == recorded, "the job's record is its own run's"
    assert _step(job) == 10 and not (job / "metrics.json").exists()


@pytest.mark.slow
def test_a_run_that_fails_at_setup_leaves_no_folder(cli, tmp_path):
    data = tmp_path / "images"
    (data / "a").mkdir(parents=True)  # a class without train/good/: refused when the data are set up
    result = cli("+experiment=smoke", "data=folder", f"data.root={data}", f"paths.root_dir={tmp_path}")
    assert result.returncode == 1 and _last_line(result).startswith("error: "), result.stderr[-2000:]
    assert not (tmp_path / "outputs" / "runs").exists(), list((tmp_path / "outputs").rglob("*"))


@pytest.mark.parametrize("result", ["checkpoints/last.ckpt", "metrics.json", "predictions/maps.npy"])
def test_a_failed_run_that_wrote_results_keeps_its_folder(tmp_path, result):
    from omegaconf import OmegaConf as Conf

    from pico_lab.__main__ import _remove_unstarted_run

    out = tmp_path / "outputs" / "runs" / "smoke" / "run"
    for name in (".hydra/config.yaml", ".hydra/run.lock", "__main__.log", result):
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_text("")
    (out / "logs").mkdir()
    cfg = Conf.create({"paths": {"output_dir": str(out), "outputs_dir": str(tmp_path / "outputs")}})
    _remove_unstarted_run(cfg)
    assert (out / result).is_file()
    (out / result).unlink()
    _remove_unstarted_run(cfg)
    assert not (tmp_path / "outputs" / "runs").exists(), "Hydra's files, a lock and an empty logs/ keep no folder"
