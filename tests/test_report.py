"""task=report rebuilds a run's and a sweep's tables and figures from saved predictions."""

from __future__ import annotations

import pytest

TABLE = [
    "+hydra.callbacks.table._target_=pico_lab.reports.sweep_table.SweepTable",
    "+hydra.callbacks.table.name=seeds",
    "+hydra.callbacks.table.row_key=experiment_name",
]


@pytest.mark.slow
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


@pytest.mark.slow
def test_report_on_a_dir_without_predictions_names_the_expected_files(cli, tmp_path):
    result = cli("task=report", f"run={tmp_path}", f"paths.root_dir={tmp_path}")
    assert result.returncode != 0
    assert "predictions/{predictions.csv,maps.npy,masks.npy,meta.json}" in result.stderr


@pytest.mark.slow
def test_report_from_another_directory_rebuilds_identical_figures(cli, tmp_path):
    """Predictions v2 store image paths relative to the data root recorded in meta.json: a run started with a
    relative data.root is reported byte-identically from any working directory (and a v1 table still loads)."""
    import json
    import shutil

    from test_data_m2ad import make_m2ad

    from pico_lab.evaluation.predictions import load_predictions

    work = tmp_path / "work"
    make_m2ad(work / "M2AD", classes=("Cube",), good=7, ng=3)
    args = ["model=toy", "data=m2ad", "data.root=M2AD", "data.image_size=24", "data.mask_size=24",
            "data.num_workers=0", "trainer.max_steps=2", "trainer.precision=32-true",
            f"paths.root_dir={tmp_path}", f"hydra.run.dir={tmp_path / 'run'}"]
    trained = cli(*args, cwd=work)
    assert trained.returncode == 0, trained.stderr[-3000:]
    run = tmp_path / "run"
    meta = json.loads((run / "predictions" / "meta.json").read_text())
    assert meta["version"] == 2 and meta["data_root"] == str((work / "M2AD").resolve())
    stored = (run / "predictions" / "predictions.csv").read_text()
    assert "Cube/Good/" in stored and str(work) not in stored, "paths relative to the data root"
    assert load_predictions(run / "predictions").table["path"].map(lambda p: p.startswith(str(work))).all()
    figure = (run / "qualitative.png").read_bytes()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    again = cli("task=report", f"run={run}", f"paths.root_dir={tmp_path}", cwd=elsewhere)
    assert again.returncode == 0, again.stderr[-3000:]
    assert (run / "qualitative.png").read_bytes() == figure
    shutil.move(str(work / "M2AD"), str(tmp_path / "moved"))  # images gone: one error line, nothing overwritten
    refused = cli("task=report", f"run={run}", f"paths.root_dir={tmp_path}", cwd=elsewhere)
    assert refused.returncode != 0 and refused.stderr.strip().splitlines()[-1].startswith("error: cannot read image")
    assert (run / "qualitative.png").read_bytes() == figure


@pytest.mark.slow
def test_report_rebuilds_a_committed_sweeps_tables_from_its_jobs_alone(cli, tmp_path):
    """A committed sweep keeps its jobs' configs and metrics, not multirun.yaml (which holds the paths of the machine
    it ran on): task=report composes the experiment the jobs name and rebuilds the light-shift tables byte for byte."""
    import shutil
    from pathlib import Path

    committed = Path(__file__).resolve().parents[1] / "outputs" / "reference" / "light_shift"
    sweep = tmp_path / "light_shift"
    shutil.copytree(committed, sweep, ignore=shutil.ignore_patterns("multirun.yaml", "predictions", "checkpoints"))
    tables = {p.name: p.read_bytes() for p in sweep.glob("light_shift*") if p.suffix in (".md", ".csv")}
    assert {"light_shift.md", "light_shift_claims.csv", "light_shift_per_illumination.md"} <= set(tables)
    for name in tables:
        (sweep / name).unlink()
    result = cli("task=report", f"run={sweep}", f"paths.root_dir={tmp_path}")
    assert result.returncode == 0, result.stderr[-2000:]
    for name, content in tables.items():
        assert (sweep / name).read_bytes() == content, name
