"""task=report rebuilds a run's and a sweep's tables and figures from saved predictions."""

from __future__ import annotations

TABLE = [
    "+hydra.callbacks.table._target_=pico_lab.reports.sweep_table.SweepTable",
    "+hydra.callbacks.table.name=seeds",
    "+hydra.callbacks.table.row_key=experiment_name",
]


def test_report_rebuilds_run_and_sweep_without_retraining(cli, tmp_path):
    sweep = tmp_path / "sweep"
    assert (
        cli(
            "-m", "+experiment=smoke", "seed=0,1", *TABLE, f"hydra.sweep.dir={sweep}", f"paths.root_dir={tmp_path}"
        ).returncode
        == 0
    )
    job = sweep / "+experiment=smoke,seed=0"
    original = (job / "metrics.json").read_text()
    for name in ("metrics.json", "metrics_per_class.md", "qualitative.png", "roc.png"):
        (job / name).unlink()
    (sweep / "seeds.md").unlink()
    result = cli("task=report", f"run='{job}'", f"paths.root_dir={tmp_path}")
    assert result.returncode == 0, result.stderr[-2000:]
    assert (job / "metrics.json").read_text() == original
    assert (job / "qualitative.png").stat().st_size > 1000 and (job / "roc.png").is_file()
    result = cli("task=report", f"run='{sweep}'", f"paths.root_dir={tmp_path}")
    assert result.returncode == 0, result.stderr[-2000:]
    assert "smoke" in (sweep / "seeds.md").read_text() and "2/2" in (sweep / "seeds.md").read_text()


def test_report_on_a_dir_without_predictions_names_the_expected_files(cli, tmp_path):
    result = cli("task=report", f"run={tmp_path}", f"paths.root_dir={tmp_path}")
    assert result.returncode != 0
    assert "predictions/{predictions.csv,maps.npy,masks.npy,meta.json}" in result.stderr
