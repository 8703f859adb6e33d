"""The Table 1 comparison: arithmetic on hand-made job dirs, and ``+experiment=baselines`` end to end.

The end-to-end test runs every method once (one seed, to stay in the test budget); merging seeds and
their interval are checked on the hand-made sweep.
"""

from __future__ import annotations

import json
import math

import pandas as pd
import pytest
from omegaconf import OmegaConf
from scipy import stats

from pico_lab.reports.claims import FAILS, HOLDS, OPEN, Claim, check_claim
from pico_lab.reports.comparison_table import ComparisonTable
from pico_lab.reports.tables import interval_half_width


def make_job(sweep, name: str, method: str, seed: int, per_class: dict | None, error: str | None = None) -> None:
    job = sweep / name
    (job / ".hydra").mkdir(parents=True)
    OmegaConf.save(OmegaConf.create({"seed": seed, "model": {"_target_": "x"}}), job / ".hydra" / "config.yaml")
    choices = {"hydra": {"runtime": {"choices": {"model": method}}}}
    OmegaConf.save(OmegaConf.create(choices), job / ".hydra" / "hydra.yaml")
    OmegaConf.save(OmegaConf.create([f"model={method}", f"seed={seed}"]), job / ".hydra" / "overrides.yaml")
    if per_class is not None:
        (job / "metrics.json").write_text(json.dumps({"per_class": per_class, "mean": {}}))
    if error:
        (job / "error.txt").write_text(error)


def scores(o: float, i: float, a: float) -> dict:
    return {"O-AUROC": o, "I-AUROC": i, "AUPRO": a}


def test_table_values_improvement_interval_and_failures(tmp_path):
    sweep = tmp_path / "sweep"
    # Dinomaly: unified, two seeds. PiCo: class-separated (one job per class), two seeds.
    make_job(sweep, "d0", "dinomaly", 0, {"Cube": scores(0.80, 0.70, 0.60), "Dice": scores(0.90, 0.80, 0.70)})
    make_job(sweep, "d1", "dinomaly", 1, {"Cube": scores(0.84, 0.72, 0.62), "Dice": scores(0.94, 0.82, 0.72)})
    make_job(sweep, "p0c", "pico", 0, {"Cube": scores(0.90, 0.75, 0.65)})
    make_job(sweep, "p0d", "pico", 0, {"Dice": scores(1.00, 0.85, None)})
    make_job(sweep, "p1c", "pico", 1, {"Cube": scores(0.92, 0.77, 0.67)})
    make_job(sweep, "p1d", "pico", 1, {"Dice": scores(0.98, 0.83, 0.75)})
    make_job(sweep, "r0", "rdpp", 0, None, error="Traceback\nRuntimeError: out of memory")
    claims = [
        {"target": "pico", "reference": "dinomaly", "metric": "O-AUROC", "margin": 0.0, "source": "T1"},
        {"target": "pico", "reference": "dinomaly", "metric": "O-AUROC", "margin": 40.0},
        {"target": "pico", "reference": "dinomaly", "metric": "AUPRO", "margin": -30.0},
        {"target": "pico", "reference": "rdpp"},
    ]
    paths = ComparisonTable(name="t", interval="t95", claims=claims).build(sweep)
    assert [p.name for p in paths] == ["t.md", "t.csv", "t.tex", "t_long.csv", "t_claims.md", "t_claims.csv",
                                       "t_claims.tex"]
    table = pd.read_csv(sweep / "t.csv", keep_default_na=False).set_index("Category")
    dino, pico = "Dinomaly (O-AUROC/I-AUROC/AUPRO)", "PiCo (O-AUROC/I-AUROC/AUPRO)"
    improvement = "Improvement (PiCo vs Dinomaly)"
    assert list(table.columns) == [dino, "RD++ (O-AUROC/I-AUROC/AUPRO)", pico, improvement]
    assert table.loc["Cube", dino] == "82.0/71.0/61.0" and table.loc["Cube", pico] == "91.0/76.0/66.0"
    assert table.loc["Dice", pico] == "99.0/84.0/75.0"  # AUPRO undefined for seed 0: seed 1 only
    assert table.loc["Cube", improvement] == "+9.0 / +5.0 / +5.0"
    # Class means per seed: Dinomaly O 0.85, 0.89; PiCo O 0.95, 0.95; PiCo AUPRO 0.65 (seed 0: Cube only), 0.71.
    assert table.loc["Average", dino] == "87.0/76.0/66.0"
    assert table.loc["Average", pico] == "95.0/80.0/68.0"
    assert table.loc["Average", improvement] == "+8.0 / +4.0 / +2.0"
    half = stats.t.ppf(0.975, 1) * math.sqrt(0.0008) / math.sqrt(2)  # std of (0.85, 0.89) = sqrt(0.0008)
    spread = table.loc["± (95 % t-interval over seeds)", dino].split("/")[0]
    assert spread == f"±{100 * half:.1f}"
    assert table.loc["runs", "RD++ (O-AUROC/I-AUROC/AUPRO)"] == "0/1"
    assert table.loc["Cube", "RD++ (O-AUROC/I-AUROC/AUPRO)"] == "failed"
    assert table.loc["runs", pico] == "4/4"
    assert table.loc["seed 0 (class mean)", dino] == "85.0/75.0/65.0"  # the values behind the interval
    assert table.loc["seed 1 (class mean)", pico] == "95.0/80.0/71.0"
    assert table.loc["seed 1 (class mean)", improvement] == "+6.0 / +3.0 / +4.0"
    assert table.loc["seed 0 (class mean)", "RD++ (O-AUROC/I-AUROC/AUPRO)"] == "—"
    # Claims: O-AUROC differences +10 (seed 0), +6 (seed 1): mean +8, t-interval 8 ± 25.4 contains 0 (not
    # resolved) and lies below 40 (does not hold); AUPRO 0, +4: 2 ± 25.4 lies above −30 (holds); RD++ failed.
    verdicts = pd.read_csv(sweep / "t_claims.csv", keep_default_na=False)
    assert verdicts["verdict"].tolist() == [OPEN, FAILS, HOLDS, OPEN]
    half = stats.t.ppf(0.975, 1) * math.sqrt(8.0) / math.sqrt(2)
    assert verdicts.loc[0, "paired differences (points)"] == "seed 0: +10.0, seed 1: +6.0"
    assert verdicts.loc[0, "mean [95 % t-interval]"] == f"+8.0 [{8 - half:+.1f}, {8 + half:+.1f}]"
    assert verdicts.loc[0, "claim"] == "PiCo − Dinomaly ≥ +0.0 O-AUROC" and verdicts.loc[0, "source"] == "T1"
    assert verdicts.loc[3, "paired differences (points)"] == "no seed in common"
    long = pd.read_csv(sweep / "t_long.csv")
    assert len(long) == 2 * 2 * 3 + 4 * 3 and set(long["method"]) == {"dinomaly", "pico"}
    assert "FAILED: RuntimeError: out of memory" in (sweep / "sweep_summary.md").read_text()
    tex = (sweep / "t.tex").read_text()
    assert r"\toprule" in tex and r"$\pm$" in tex


def test_improvement_pairs_seeds_while_a_sweep_is_under_way(tmp_path):
    # The reference has run seed 0 only, the target seeds 0 and 1: the improvement is seed 0's difference,
    # not the target's two-seed mean against one reference seed; each method's own column keeps all its seeds.
    sweep = tmp_path / "sweep"
    make_job(sweep, "d0", "dinomaly", 0, {"Cube": scores(0.80, 0.70, 0.60)})
    make_job(sweep, "p0", "pico", 0, {"Cube": scores(0.78, 0.72, 0.60)})
    make_job(sweep, "p1", "pico", 1, {"Cube": scores(0.90, 0.80, 0.70)})
    ComparisonTable(name="t").build(sweep)
    table = pd.read_csv(sweep / "t.csv", keep_default_na=False).set_index("Category")
    improvement = "Improvement (PiCo vs Dinomaly)"
    assert table.loc["Average", "PiCo (O-AUROC/I-AUROC/AUPRO)"] == "84.0/76.0/65.0"
    assert table.loc["Cube", improvement] == "-2.0 / +2.0 / +0.0"
    assert table.loc["Average", improvement] == "-2.0 / +2.0 / +0.0"


def test_interval_kinds_and_bad_settings():
    assert interval_half_width([0.5]) is None
    assert interval_half_width([1.0, 3.0], "std") == pytest.approx(math.sqrt(2))
    assert interval_half_width([1.0, 2.0, 3.0]) == pytest.approx(stats.t.ppf(0.975, 2) / math.sqrt(3))
    with pytest.raises(ValueError, match="interval"):
        ComparisonTable(interval="ci")
    with pytest.raises(ValueError, match=r"claims\[0\].*expected keys target, reference"):
        ComparisonTable(claims=[{"target": "pico", "against": "dinomaly"}])


def test_claim_verdict_needs_two_seeds_and_pairs_only_shared_seeds():
    claim = Claim("pico", "dinomaly", margin=1.0)
    one = check_claim(claim, {0: 0.9}, {0: 0.5})
    assert one.mean == pytest.approx(40.0) and one.half_width is None and one.verdict == OPEN
    paired = check_claim(claim, {0: 0.80, 1: 0.81, 2: 0.70}, {0: 0.70, 1: 0.70})  # seed 2 has no partner
    assert list(paired.differences) == [0, 1] and paired.mean == pytest.approx(10.5)
    assert paired.half_width == pytest.approx(stats.t.ppf(0.975, 1) * math.sqrt(0.5) / math.sqrt(2))
    assert paired.verdict == HOLDS  # 10.5 ± 6.35: [4.1, 16.9] lies above 1.0
    assert check_claim(Claim("pico", "dinomaly", margin=20.0), {0: 0.80, 1: 0.81}, {0: 0.70, 1: 0.70}).verdict == FAILS
    assert check_claim(Claim("pico", "dinomaly", margin=10.0), {0: 0.80, 1: 0.81}, {0: 0.70, 1: 0.70}).verdict == OPEN


TINY = [
    "data=synthetic",
    "data.image_size=28",
    "data.train_objects=2",
    "data.val_objects=1",
    "data.test_objects=2",
    "data.views=2",
    "trainer.max_steps=2",
    "trainer.limit_val_batches=1",
    "trainer.limit_test_batches=2",
    "callbacks.evaluator.bootstrap_samples=0",
    'hydra.sweeper.params.seed="0"',
    "hydra.sweep.subdir=${hydra.job.num}",
]


@pytest.mark.slow
def test_baselines_experiment_runs_the_grid_and_writes_table_1(cli, tmp_path):
    sweep = tmp_path / "sweep"
    result = cli(
        "+experiment=baselines",
        *TINY,
        # fp32: the grid's plumbing is under test, not its precision (bf16 is emulated, ≈ 8× slower, on an
        # AVX2-only CPU, where this test took 569 s of its 900-s limit at bf16; the other end-to-end tests keep the
        # default bf16)
        "model.backbone.precision=fp32",
        "trainer.precision=32",
        f"hydra.sweep.dir={sweep}",
        f"paths.root_dir={tmp_path}",
        env={"OMP_NUM_THREADS": "1"},
        timeout=900,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    table = pd.read_csv(sweep / "baselines.csv", keep_default_na=False).set_index("Category")
    methods = ["PatchCore", "Dinomaly", "RD++", "MSFlow", "INP-Former", "PiCo"]
    assert [c.split(" (")[0] for c in table.columns] == [*methods, "Improvement"]
    assert list(table.index) == ["stripes", "waves", "Average", "± (95 % t-interval over seeds)", "runs",
                                 "seed 0 (class mean)"]
    assert (table.loc["runs"].iloc[:6] == "1/1").all(), table.loc["runs"].tolist()
    assert (table.loc["± (95 % t-interval over seeds)"].iloc[:6] == "n/a/n/a/n/a").all()  # one seed: no interval
    assert all(len(cell.split("/")) == 3 for cell in table.loc["Average"].iloc[:6])
    for suffix in ("md", "tex"):
        assert (sweep / f"baselines.{suffix}").is_file()
    claims = pd.read_csv(sweep / "baselines_claims.csv", keep_default_na=False)
    assert len(claims) == 4 and (claims["verdict"] == "not resolved").all()  # one seed decides nothing
    jobs = sorted(p.name for p in sweep.iterdir() if p.is_dir())
    assert len(jobs) == 6
