"""``+experiment=ablation`` runs its own grid and writes the three table files (tiny overrides)."""

from __future__ import annotations

import pandas as pd

TINY_PICO = [
    "data=synthetic",
    "data.image_size=28",
    "data.train_objects=2",
    "data.test_objects=2",
    "data.views=4",
    "trainer.max_steps=2",
    "trainer.limit_val_batches=1",
    "trainer.limit_test_batches=2",
    "model.input_size=28",  # 2 x 2 ViT tokens: the grid logic, not the model, is under test
    "hydra.sweeper.params.seed=0",
]


def test_ablation_grid_writes_tables(cli, tmp_path):
    sweep = tmp_path / "sweep"
    result = cli(
        "+experiment=ablation", *TINY_PICO, f"hydra.sweep.dir={sweep}", f"paths.root_dir={tmp_path}", timeout=900
    )
    assert result.returncode == 0, result.stderr[-3000:]
    for suffix in ("md", "csv", "tex"):
        assert (sweep / f"ablation.{suffix}").is_file(), suffix
    table = pd.read_csv(sweep / "ablation.csv")
    assert len(table) == 6 and table["variant"].iloc[3].startswith("(d)")
    assert (table["runs"] == "1/1").all(), table["runs"].tolist()
    values = pd.to_numeric(table["O-AUROC"])  # one seed per variant: the mean alone, no "± std"
    assert values.between(0, 100).all()
    assert r"\toprule" in (sweep / "ablation.tex").read_text()
    jobs = sorted(p.name for p in sweep.iterdir() if p.is_dir())
    assert len(jobs) == 6 and all("+ablation=" in j and "seed=" in j for j in jobs)


def test_mean_std_has_no_spread_for_one_value():
    from pico_lab.reports.tables import mean_std

    assert mean_std([0.5]) == "50.0"
    assert mean_std([0.5, 0.7]) == "60.0 ± 14.1"
