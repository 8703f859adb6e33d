"""Fault-isolated sweeps: a failing job is recorded, the others finish, a re-run skips finished jobs."""

from __future__ import annotations

import json

import pandas as pd
import pytest

TABLE = [
    "+hydra.callbacks.table._target_=pico_lab.reports.sweep_table.SweepTable",
    "+hydra.callbacks.table.name=widths",
    "+hydra.callbacks.table.row_key=model.width",
    "+hydra.callbacks.table.metrics=[O-AUROC]",
]


@pytest.mark.slow
def test_failed_job_is_recorded_and_rerun_skips_finished_jobs(cli, tmp_path):
    sweep = tmp_path / "sweep"
    args = [
        "-m",
        "+experiment=smoke",
        "model.width=8,-1",
        *TABLE,
        f"hydra.sweep.dir={sweep}",
        f"paths.root_dir={tmp_path}",
    ]
    first = cli(*args)
    assert first.returncode != 0 and "1 job(s) failed" in first.stderr
    ok_job, bad_job = sweep / "+experiment=smoke,model.width=8", sweep / "+experiment=smoke,model.width=-1"
    assert (ok_job / "metrics.json").is_file() and not (bad_job / "metrics.json").exists()
    assert "width" in (bad_job / "error.txt").read_text() or "Error" in (bad_job / "error.txt").read_text()
    table = pd.read_csv(sweep / "widths.csv").set_index("variant")
    assert table.loc[-1, "O-AUROC"] == "failed"
    assert 0 <= float(table.loc[8, "O-AUROC"]) <= 100  # one job per row: the mean alone
    assert "FAILED" in (sweep / "sweep_summary.md").read_text()

    stamp = (ok_job / "metrics.json").stat().st_mtime_ns
    as_run = (ok_job / ".hydra" / "config.yaml").read_text()
    moved = f"paths.outputs_dir={tmp_path / 'elsewhere'}"  # changes the composed config, not the job dirs
    second = cli(*args, moved)
    assert "skipping finished job +experiment=smoke,model.width=8" in second.stdout + second.stderr
    assert (ok_job / "metrics.json").stat().st_mtime_ns == stamp
    assert (ok_job / ".hydra" / "config.yaml").read_text() == as_run, "the finished job's config was overwritten"
    assert "elsewhere" in (bad_job / ".hydra" / "config.yaml").read_text()  # the job that ran again: its new config
    assert (bad_job / "error.txt").is_file(), "the failing job ran again and failed again"

    # the same job in another grid (a label changed): copied from the finished one, not run
    other = tmp_path / "other"
    third = cli("-m", "+experiment=smoke", "model.width=8", "experiment_name=relabelled", f"hydra.sweep.dir={other}",
                f"paths.root_dir={tmp_path}", f"reuse.from=[{sweep}]")
    assert third.returncode == 0, third.stderr[-2000:]
    reused = other / "+experiment=smoke,experiment_name=relabelled,model.width=8"
    assert "reusing finished job" in third.stdout + third.stderr
    assert json.loads((reused / "metrics.json").read_text()) == json.loads((ok_job / "metrics.json").read_text())
    assert str(ok_job) in (reused / "reused_from.txt").read_text()
    assert "relabelled" in (reused / ".hydra" / "config.yaml").read_text()
    assert not (reused / "checkpoints").exists()


@pytest.mark.slow
def test_main_defaults_grid_tables_the_validation_loss_per_grid_point(cli, tmp_path):
    sweep = tmp_path / "grid"
    result = cli("+experiment=main_defaults", "model=toy", "data=synthetic", "trainer.max_steps=3",
                 "trainer.precision=32-true",
                 f"hydra.sweep.dir={sweep}", f"paths.root_dir={tmp_path}")
    assert result.returncode == 0, result.stderr[-3000:]
    table = (sweep / "main_defaults.md").read_text()
    assert "validation.loss" in table and "+schedule=cosine" in table and "+schedule=wsd" in table
    losses = [json.loads((job / "metrics.json").read_text())["validation"]["loss"] for job in sweep.glob("*schedule*")]
    assert len(losses) == 6 and None not in losses
    tabled = pd.read_csv(sweep / "main_defaults.csv", dtype={"validation.loss": str})["validation.loss"]
    assert sorted(tabled) == sorted(f"{v:.4f}" for v in losses)  # the loss as it is, not scaled like a % metric


def test_job_dirname_keeps_short_names_and_shortens_long_ones_uniquely():
    from pico_lab import NAME_MAX, job_dirname

    assert job_dirname("+ablation=d_full,+experiment=ablation,seed=0") == "+ablation=d_full,+experiment=ablation,seed=0"
    assert job_dirname("") == ""
    long_a = ",".join(f"key{i}=value" for i in range(40))
    long_b = long_a.replace("key39=value", "key39=other")  # differs only past the kept head
    short_a, short_b = job_dirname(long_a), job_dirname(long_b)
    assert len(short_a.encode()) == NAME_MAX and len(short_b.encode()) == NAME_MAX
    assert short_a != short_b and short_a == job_dirname(long_a)  # one folder per override set, found again on resume
    assert short_a.startswith(long_a[:200])
    accented = "data.name=" + "é" * 200  # 2 bytes per character: the cut must not split one
    assert len(job_dirname(accented).encode()) <= NAME_MAX
    job_dirname(accented).encode().decode()
