"""Scaling past one process: DDP test equivalence (gloo, 2 CPU processes) and Hydra launchers."""

from __future__ import annotations

import json

import pandas as pd
import pytest


def _test_run(cli, root, ckpt, *extra):
    result = cli("+experiment=smoke", "task=test", f"ckpt={ckpt}", f"paths.root_dir={root}", *extra)
    assert result.returncode == 0, result.stderr[-3000:]
    (metrics,) = root.rglob("metrics.json")
    return result, metrics.parent


@pytest.mark.slow
def test_ddp_test_metrics_equal_single_process(cli, tmp_path, smoke_checkpoint):
    _, single = _test_run(cli, tmp_path / "single", smoke_checkpoint)
    result, ddp = _test_run(cli, tmp_path / "ddp", smoke_checkpoint, "trainer=ddp", "trainer.accelerator=cpu")
    assert "merged 2 prediction shards (0 duplicate images dropped)" in result.stdout + result.stderr
    a, b = (json.loads((d / "metrics.json").read_text()) for d in (single, ddp))
    assert a["mean"] == b["mean"] and a["per_class"] == b["per_class"] and a["num_images"] == b["num_images"]
    table_a, table_b = (pd.read_csv(d / "predictions" / "predictions.csv").sort_values("path") for d in (single, ddp))
    assert len(table_b) == len(table_a) == table_b["path"].nunique(), "no padding, no drops"
    assert (table_a["pred_score"].to_numpy() == table_b["pred_score"].to_numpy()).all()


@pytest.mark.slow
@pytest.mark.parametrize(
    "launcher",
    [
        ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"],
        ["hydra/launcher=submitit_local", "hydra.launcher.timeout_min=10"],
    ],
)
def test_sweep_launchers_run_every_job(cli, tmp_path, launcher):
    sweep = tmp_path / "sweep"
    result = cli(
        "-m",
        "+experiment=smoke",
        "seed=0,1",
        *launcher,
        f"hydra.sweep.dir={sweep}",
        f"paths.root_dir={tmp_path}",
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    done = sorted(p.parent.name for p in sweep.rglob("metrics.json"))
    assert done == ["+experiment=smoke,seed=0", "+experiment=smoke,seed=1"], done
