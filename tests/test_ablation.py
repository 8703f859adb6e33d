"""``+experiment=ablation`` runs its own grid and writes the three table files (tiny overrides)."""

from __future__ import annotations

import pandas as pd
import pytest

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
    # fp32: the grid, not its precision, is under test (bf16 is emulated, several times slower, on AVX2-only CPUs);
    # with these overrides every job's override_dirname passes 255 bytes, so the folder names are shortened too
    "model.backbone.precision=fp32",
    "trainer.precision=32",
]


@pytest.mark.slow
def test_ablation_grid_writes_tables(cli, tmp_path):
    sweep = tmp_path / "sweep"
    result = cli(
        "+experiment=ablation", *TINY_PICO, f"hydra.sweep.dir={sweep}", f"paths.root_dir={tmp_path}", timeout=900
    )
    assert result.returncode == 0, result.stderr[-3000:]
    for suffix in ("md", "csv", "tex"):
        assert (sweep / f"ablation.{suffix}").is_file(), suffix
    table = pd.read_csv(sweep / "ablation.csv", keep_default_na=False).set_index("Category")
    variants = [c.split(" (O-AUROC")[0] for c in table.columns]
    assert variants[:6] == ["(a) Stage I + bMLP", "(b) + DIR α=0.1", "(c) + DIR α=0.2", "(d) + DIR α=0.1 + LA3 (full)",
                            "(e) = (d) + CIB", "(f) = (d) − Stage I"]
    assert variants[6].startswith("Improvement ((d)")
    assert (table.loc["runs"].iloc[:6] == "1/1").all(), table.loc["runs"].tolist()
    for cell in table.loc["Average"].iloc[:6]:  # one seed per variant: the class means, each in [0, 100]
        assert all(0 <= float(v) <= 100 for v in cell.split("/")), cell
    assert r"\toprule" in (sweep / "ablation.tex").read_text()
    claims = pd.read_csv(sweep / "ablation_claims.csv", keep_default_na=False)
    assert claims["claim"].str.startswith("(d) + DIR α=0.1 + LA3 (full) − ").sum() == 3
    assert (claims["verdict"] == "not resolved").all()  # one seed decides nothing
    jobs = sorted(p.name for p in sweep.iterdir() if p.is_dir())
    assert len(jobs) == 6 and all(j.startswith("+ablation=") for j in jobs)
    assert all(len(j.encode()) == 255 for j in jobs), [len(j) for j in jobs]  # shortened: no "File name too long"
    overrides = (sweep / jobs[0] / ".hydra" / "overrides.yaml").read_text()
    assert "seed=0" in overrides and "trainer.precision=32" in overrides  # every override kept beside the job


def test_mean_std_has_no_spread_for_one_value():
    from pico_lab.reports.tables import mean_std

    assert mean_std([0.5]) == "50.0"
    assert mean_std([0.5, 0.7]) == "60.0 ± 14.1"
