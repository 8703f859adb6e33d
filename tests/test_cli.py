"""The command line as a user runs it: real Hydra, real Lightning, in subprocesses."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from pico_lab.configs import group_options, load_option

TINY = ["trainer.max_epochs=1", "trainer.limit_train_batches=2", "trainer.limit_val_batches=1"]


def _single_run_experiments() -> list[str]:
    """Training experiments without a sweep of their own (grid experiments and other tasks, e.g.
    ``active``, have their own tests with tiny overrides)."""
    options = {o: load_option("experiment", o) for o in group_options("experiment")}

    def extends(option: str) -> list[str]:  # the experiments it builds on (its defaults entries)
        path = Path(__file__).resolve().parents[1] / "conf" / "experiment" / f"{option}.yaml"
        defaults = OmegaConf.load(path).get("defaults", []) if path.is_file() else []
        return [d for d in defaults if isinstance(d, str) and d in options]

    def sweeps(option: str) -> bool:  # its own sweeper, or one from an experiment it extends
        return "sweeper" in str(options[option].get("hydra", {})) or any(sweeps(d) for d in extends(option))

    def task(option: str) -> str:  # its own task, else that of an experiment it extends (e.g. active_unseen_light)
        own = options[option].get("task")
        return own or next((task(d) for d in extends(option) if task(d) != "train"), "train")

    return [o for o in options if not sweeps(o) and task(o) == "train"]


def _run_dirs(root: Path, kind: str) -> list[Path]:
    return sorted(p.parent for p in (root / "outputs" / kind).rglob("metrics.json"))


@pytest.mark.slow
def test_smoke_experiment_writes_run_dir(cli, tmp_path):
    result = cli("+experiment=smoke", f"paths.root_dir={tmp_path}")
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = _run_dirs(tmp_path, "runs")
    assert run.parent.name == "smoke"
    assert (run / ".hydra" / "config.yaml").is_file()
    assert (run / "checkpoints" / "last.ckpt").is_file()
    assert (run / "logs" / "metrics.csv").is_file()
    metrics = json.loads((run / "metrics.json").read_text())
    assert set(metrics["per_class"]) == {"stripes", "waves"}
    # Hyper-parameters are plain containers: the checkpoint loads without unpickling code.
    ckpt = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)
    assert ckpt["hyper_parameters"]["config"]["experiment_name"] == "smoke"
    assert str(run) in result.stdout + result.stderr, "the run should print where its outputs went"


@pytest.mark.slow
def test_test_task_reloads_checkpoint(cli, tmp_path):
    assert cli("+experiment=smoke", f"paths.root_dir={tmp_path}").returncode == 0
    (run,) = _run_dirs(tmp_path, "runs")
    trained = json.loads((run / "metrics.json").read_text())
    result = cli(
        "+experiment=smoke", "task=test", f"ckpt={run / 'checkpoints' / 'last.ckpt'}", f"paths.root_dir={tmp_path}"
    )
    assert result.returncode == 0, result.stderr[-3000:]
    tested = [p for p in _run_dirs(tmp_path, "runs") if p != run]
    assert json.loads((tested[0] / "metrics.json").read_text())["mean"] == trained["mean"]


@pytest.mark.slow
def test_multirun_job_dirs_are_named_by_overrides(cli, tmp_path):
    result = cli("-m", "+experiment=smoke", "seed=0,1", *TINY, f"paths.root_dir={tmp_path}")
    assert result.returncode == 0, result.stderr[-3000:]
    names = sorted(p.name for p in _run_dirs(tmp_path, "multirun"))
    assert len(names) == 2
    assert all(n.startswith("+experiment=smoke,seed=") for n in names), names
    assert {n.split("seed=")[1].split(",")[0] for n in names} == {"0", "1"}


@pytest.mark.slow
def test_every_single_run_experiment_smoke_runs(cli, tmp_path):
    experiments = _single_run_experiments()
    assert "smoke" in experiments
    result = cli("-m", f"+experiment={','.join(experiments)}", *TINY, f"paths.root_dir={tmp_path}", timeout=900)
    assert result.returncode == 0, result.stderr[-3000:]
    assert len(_run_dirs(tmp_path, "multirun")) == len(experiments)


@pytest.mark.slow
def test_list_prints_every_plugin_with_its_config(cli, tmp_path):
    result = cli("task=list", f"paths.root_dir={tmp_path}")
    assert result.returncode == 0, result.stderr[-3000:]
    assert "model" in result.stdout and "toy" in result.stdout and "model/toy.yaml" in result.stdout
    assert not (tmp_path / "outputs").exists() or not any((tmp_path / "outputs").rglob("*.yaml"))


@pytest.mark.slow
def test_bench_writes_json_and_markdown(cli, tmp_path):
    result = cli("task=bench", "bench.suites=[config]", "bench.repeats=1", f"paths.root_dir={tmp_path}")
    assert result.returncode == 0, result.stderr[-3000:]
    (bench_json,) = (tmp_path / "outputs").rglob("bench.json")
    rows = json.loads(bench_json.read_text())["rows"]
    assert rows[0]["suite"] == "config" and rows[0]["value"] > 0
    timings = {r["name"]: r["value"] for r in rows if r["suite"] == "bench"}
    assert timings["suite config: wall time"] > 0
    assert timings["every suite above: wall time"] == timings["suite config: wall time"]
    assert (bench_json.parent / "bench.md").is_file()


@pytest.mark.slow
def test_bad_input_exits_nonzero_with_clear_message_and_writes_nothing(cli, tmp_path):
    cases = {
        ("model=nope",): "error: model=nope: no such option; options: ",
        ("trainr.max_epochs=1",): "error: trainr is not a key of the config (did you mean 'trainer'?)",
        ("task=trian",): "unknown task plugin 'trian' (did you mean 'train'?); known task plugins:",
        ("task=bench", "bench.suites=[nope]"): "unknown suite(s) ['nope']",
        ("task=test",): "task=test needs ckpt=PATH",
    }
    for args, message in cases.items():
        result = cli(*args, f"paths.root_dir={tmp_path}")
        assert result.returncode != 0, args
        assert message in result.stdout + result.stderr, (args, result.stderr[-2000:])
    leftovers = [p for p in (tmp_path / "outputs").rglob("*") if p.is_file()] if (tmp_path / "outputs").exists() else []
    assert not leftovers, f"runs that never started left files: {leftovers}"


def test_pending_task_says_so_in_one_line(cli, tmp_path):
    pending = __import__("pico_lab.tasks.pending", fromlist=["PENDING"]).PENDING
    for name in pending:
        result = cli(f"task={name}", f"paths.root_dir={tmp_path}")
        assert result.returncode == 0
        assert f"task={name}" in result.stdout and "not built yet" in result.stdout
