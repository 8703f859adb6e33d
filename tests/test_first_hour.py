"""A new user's first hour: a mistake is one line, answered before torch is imported; ``--help`` says what there is
(installed plugins included); progress lines have totals and ETAs; the log ends with the metrics; predictions and
exported models go to folders of their own, named in the last log line."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
from conftest import REPO, run_cli
from test_plugin_guide import _install_readme_plugin

#: Runs the command line as ``python -m pico_lab`` does, then says on stderr whether torch or Lightning were imported
#: (printed before the interpreter prints the ``error:`` line of SystemExit).
PROBE = """
import sys
sys.argv = ["pico_lab", *sys.argv[1:]]
from pico_lab.__main__ import cli
try:
    cli()
finally:
    print("heavy imports:", sorted(m for m in ("torch", "lightning") if m in sys.modules), file=sys.stderr)
"""


def _probe(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", PROBE, *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "HYDRA_FULL_ERROR": "0"},
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["task=nope"], "error: task=nope: unknown task plugin 'nope'; known task plugins: "),
        (["task=trian"], "error: task=trian: unknown task plugin 'trian' (did you mean 'train'?)"),
        (["trainer.max_steps=abc"], "error: trainer.max_steps='abc' is a str; expected int"),
        (["seed=abc"], "error: seed='abc' is a str; expected int"),
        (["data=m2ad", "data.root=/nonexistent"], "error: data.root=/nonexistent: no such directory"),
        (["task=test", "ckpt=/nonexistent/last.ckpt"], "error: checkpoint /nonexistent/last.ckpt does not exist"),
    ],
)
def test_user_errors_are_answered_before_torch_is_imported(tmp_path, args, message):
    result = _probe(*args, f"paths.root_dir={tmp_path}")
    assert result.returncode != 0
    assert result.stdout == "", "nothing before the error line"
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 2 and lines[0] == "heavy imports: []", result.stderr[-2000:]
    assert lines[1].startswith(message), lines
    assert not (tmp_path / "outputs").exists(), "no run folder"


def test_missing_data_root_is_exactly_one_line_and_no_run_folder(cli, tmp_path):
    result = cli("data=m2ad", "data.root=/nonexistent", f"paths.root_dir={tmp_path}")
    assert result.returncode != 0
    assert result.stdout == "" and len(result.stderr.strip().splitlines()) == 1, result.stdout + result.stderr
    assert result.stderr.startswith("error: data.root=/nonexistent: no such directory; expected an M2AD-layout root")
    assert not (tmp_path / "outputs").exists()


@pytest.fixture(scope="module")
def plugin_env(tmp_path_factory) -> dict:
    """The plugin guide's ``pico_lab_gamma`` (a ``stage/photometric/gamma.yaml`` config) installed offline."""
    root = tmp_path_factory.mktemp("plugin")
    _install_readme_plugin(root / "src", root / "site")
    return {"PYTHONPATH": str(root / "site")}


@pytest.mark.slow
def test_help_lists_tasks_groups_with_plugin_configs_and_precision(cli, tmp_path, plugin_env):
    result = cli("--help", f"paths.root_dir={tmp_path}", env=plugin_env)
    assert result.returncode == 0, result.stderr[-2000:]
    text = result.stdout
    assert text.startswith("PiCo-Lab: ") and "python -m pico_lab +experiment=smoke" in text
    tasks = text.split("tasks (task=NAME")[1].split("config groups")[0]
    assert {"train", "test", "predict", "export", "list", "report"} <= {
        line.split()[0] for line in tasks.splitlines()[1:] if line.strip()
    }
    photometric = next(line for line in text.splitlines() if line.strip().startswith("stage/photometric "))
    assert {"identity", "retinex", "gamma"} <= set(photometric.split(None, 1)[1].replace(",", " ").split())
    assert "precision=auto|fp32|bf16" in text and "--hydra-help" in text
    assert not (tmp_path / "outputs").exists()
    hydra_help = cli("--hydra-help")
    assert hydra_help.returncode == 0 and "--multirun" in hydra_help.stdout, "Hydra's own help is still there"


@pytest.mark.slow
def test_group_option_typo_suggests_plugin_options(cli, tmp_path, plugin_env):
    result = cli(
        "+experiment=smoke", "stage/photometric@model.photometric=gama", f"paths.root_dir={tmp_path}", env=plugin_env
    )
    assert result.returncode != 0
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith("error: stage/photometric@model.photometric=gama: no such option (did you mean 'gamma'?)")
    assert "gamma" in line.split("options: ")[1].split(", ")


def test_help_quick_start_commands_compose_and_tasks_match_the_registry():
    from hydra.core.global_hydra import GlobalHydra

    from pico_lab import registry
    from pico_lab.configs import compose_config
    from pico_lab.tasks.listing import QUICK_START, builtin_tasks

    assert set(builtin_tasks()) == set(registry.names("task")), "the tasks read from the source are the registered"
    assert len(QUICK_START) >= 5
    for args in QUICK_START:
        if "-m" in args:
            continue
        try:
            assert compose_config(args).task in builtin_tasks(), args
        finally:
            GlobalHydra.instance().clear()


def test_progress_totals_etas_and_metric_summary():
    from pico_lab.progress import _EvaluationProgress, duration, evaluation_images, metric_summary, training_steps

    assert duration(510) == "8 min 30 s" and duration(7) == "7 s" and duration(3900) == "1 h 05 min"
    loader = SimpleNamespace(dataset=list(range(4320)), batch_size=32)
    trainer = SimpleNamespace(
        test_dataloaders=loader, num_test_batches=[135], val_dataloaders=[loader], num_val_batches=[2]
    )
    assert evaluation_images(trainer, "test") == 4320
    assert evaluation_images(trainer, "validation") == 64, "limit_val_batches cuts the pass"
    assert training_steps(SimpleNamespace(max_steps=-1, estimated_stepping_batches=50)) == 50
    assert training_steps(SimpleNamespace(max_steps=200, estimated_stepping_batches=50)) == 200
    assert training_steps(SimpleNamespace(max_steps=-1, estimated_stepping_batches=float("inf"))) is None
    progress = _EvaluationProgress("test", 4320)
    progress.images, progress.first_batch = 640, progress.started
    line = progress.line()
    assert line.startswith("test: 640/4320 images, ") and " img/s, ETA " in line
    metrics = {
        "mean": {"O-AUROC": 0.71104, "O-AUROC_ci_low": 0.6, "I-AUROC": 0.7049, "AUPRO": 0.679},
        "per_class": {"a": {}, "b": {}},
    }
    assert metric_summary(metrics) == "test, mean of 2 classes (%): O-AUROC 71.1  I-AUROC 70.5  AUPRO 67.9"


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    root = tmp_path_factory.mktemp("smoke")
    result = run_cli(
        "+experiment=smoke",
        "callbacks.progress_log.every_n_steps=2",
        "callbacks.progress_log.every_n_batches=1",
        f"paths.root_dir={root}",
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return root, result


@pytest.mark.slow
def test_log_has_totals_and_ends_with_the_metric_summary(smoke_run):
    root, result = smoke_run
    (log_file,) = (root / "outputs" / "runs").rglob("__main__.log")
    lines = log_file.read_text().strip().splitlines()
    steps = [line for line in lines if "train step " in line]
    assert steps and "/?" not in steps[0], "an epoch-bounded fit knows its step total"
    assert any(
        "test: " in line and " images, " in line and "ETA" in line and "/" in line.split("test: ")[1] for line in lines
    ), "test progress with total and ETA"
    assert "- test, mean of " in lines[-1] and "(%): " in lines[-1], lines[-3:]
    assert "Test metric" not in result.stdout + result.stderr, "Lightning's raw table is not printed"


@pytest.mark.slow
def test_predict_and_export_write_to_their_own_folders_named_last(cli, smoke_run, tmp_path):
    root, _ = smoke_run
    (ckpt,) = root.rglob("last.ckpt")
    images = tmp_path / "images"
    images.mkdir()
    import cv2
    import numpy as np

    cv2.imwrite(str(images / "a.png"), (np.random.default_rng(0).random((40, 40, 3)) * 255).astype(np.uint8))
    for args, kind, made in (
        (["task=predict", f"input={images}"], "predict", "predictions.csv"),
        (["task=export"], "export", "model.onnx"),
    ):
        result = cli(*args, f"ckpt={ckpt}", f"paths.root_dir={tmp_path}")
        assert result.returncode == 0, result.stderr[-3000:]
        (folder,) = (tmp_path / "outputs" / kind).iterdir()
        assert (folder / made).is_file()
        last = (folder / "__main__.log").read_text().strip().splitlines()[-1]
        assert str(folder) in last, last
        assert "TracerWarning" not in result.stdout + result.stderr
    assert not (tmp_path / "outputs" / "runs").exists()
