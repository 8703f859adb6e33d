"""The illumination-shift evaluation: metrics blocks per test condition, tables reading a block, and the
difference-of-differences claim — on hand-made predictions and job dirs whose numbers are checked by hand."""

from __future__ import annotations

import json
import re
from functools import partial

import lightning as L
import numpy as np
import pandas as pd
import pytest
import torch
from omegaconf import OmegaConf

from pico_lab.data.synthetic import SyntheticDataModule
from pico_lab.errors import ConfigError
from pico_lab.evaluation.evaluate import EvaluationSettings, evaluate_predictions
from pico_lab.evaluation.evaluator import Evaluator
from pico_lab.evaluation.predictions import PredictionsError, PredictionWriter, load_predictions
from pico_lab.models.module import AnomalyModule
from pico_lab.models.toy import ReconstructionMSE, ToyAutoencoder
from pico_lab.reports.claims import FAILS, HOLDS, OPEN, Claim, check_claim, within_seed_difference
from pico_lab.reports.comparison_table import ComparisonTable
from pico_lab.tasks.report import report_run, report_sweep

LIGHTS = ("I01", "I02", "I03")
SPLIT = {"train": ["I01", "I02"], "heldout": ["I03"]}
# Image score of each Ring object under each light (one view). By hand, object score = mean over the
# block's lights: training lights G1 .2, G2 .2, N1 .8, N2 .7 -> O-AUROC 1; held-out light G1 .8, G2 .2,
# N1 .5, N2 .1 -> of the 4 (NG, Good) pairs only N1 > G2 is ordered -> 0.25; all lights G1 .4, G2 .2,
# N1 .7, N2 .5 -> 1.
SCORES = {
    "Good_1": (0.1, 0.3, 0.8),
    "Good_2": (0.2, 0.2, 0.2),
    "NG_1": (0.9, 0.7, 0.5),
    "NG_2": (0.6, 0.8, 0.1),
}
TYPES = [["Ring", "NG_1", "crack"], ["Ring", "NG_2", "stain"]]
SETTINGS = EvaluationSettings(bootstrap_samples=50)


def write_predictions(directory, lights=LIGHTS, split=SPLIT) -> None:
    """Ring (scores above) and Tube (perfectly separated) under ``lights``; 8x8 maps, NG masks."""
    writer = PredictionWriter(directory)
    for c, category in enumerate(("Ring", "Tube")):
        for o, (obj, per_light) in enumerate(SCORES.items()):
            ng = obj.startswith("NG")
            chosen = [(i, light, score) for i, (light, score) in enumerate(zip(LIGHTS, per_light)) if light in lights]
            mask = np.zeros((len(chosen), 1, 8, 8), np.float32)
            if ng:
                mask[:, :, 2:5, 2:5] = 1.0
            # each image's map depends on (class, object, light) only, so a subset writes the same maps
            noise = np.stack([np.random.default_rng([c, o, i]).random((1, 8, 8)) for i, _, _ in chosen])
            maps = (noise + mask * np.array([s for _, _, s in chosen])[:, None, None, None]).astype(np.float32)
            scores = [s + 2.0 * c * (1 + ng) for _, _, s in chosen]  # Tube: Good above 2, NG above 4 (perfect)
            writer.append({
                "anomaly_map": torch.from_numpy(maps), "mask": torch.from_numpy(mask),
                "pred_score": torch.tensor(scores), "label": torch.full((len(chosen),), int(ng)),
                "object_label": torch.full((len(chosen),), int(ng)), "category": [category] * len(chosen),
                "object": [obj] * len(chosen), "view": ["A000"] * len(chosen),
                "illumination": [light for _, light, _ in chosen],
                "path": [f"{category}/{obj}/{light}.png" for _, light, _ in chosen], "mask_path": [""] * len(chosen),
            })
    meta = {"image_threshold": 0.5, "defect_types": TYPES}
    if split is not None:
        meta["illumination_split"] = split
    writer.close(meta)


@pytest.fixture(scope="module")
def blocks(tmp_path_factory):
    directory = tmp_path_factory.mktemp("light_shift")
    write_predictions(directory)
    return directory, evaluate_predictions(load_predictions(directory), SETTINGS, 0.5)


def test_blocks_hold_the_hand_computed_values(blocks):
    _, metrics = blocks
    assert metrics["illumination_split"] == SPLIT
    assert sorted(metrics["per_illumination"]) == list(LIGHTS)
    ring = {name: metrics[name]["per_class"]["Ring"]["O-AUROC"] for name in ("in_distribution", "shifted")}
    assert ring == {"in_distribution": 1.0, "shifted": 0.25}
    assert metrics["per_class"]["Ring"]["O-AUROC"] == 1.0
    assert [metrics["per_illumination"][light]["per_class"]["Ring"]["O-AUROC"] for light in LIGHTS] == [1.0, 1.0, 0.25]
    assert metrics["shifted"]["mean"]["O-AUROC"] == pytest.approx((0.25 + 1.0) / 2)  # Ring and (perfect) Tube
    assert metrics["in_distribution"]["illuminations"] == ["I01", "I02"] and metrics["shifted"]["num_images"] == 8
    assert metrics["per_illumination"]["I02"]["illuminations"] == ["I02"]
    # Per defect type (Ring's NG objects), held out: crack (NG_1 .5) beats one Good of two, stain (NG_2 .1) none.
    shifted_types = metrics["shifted"]["per_defect_type"]
    assert shifted_types["crack"]["classes"] == ["Ring"] and shifted_types["crack"]["good_objects"] == 2
    assert (shifted_types["crack"]["O-AUROC"], shifted_types["stain"]["O-AUROC"]) == (0.5, 0.0)
    assert metrics["in_distribution"]["per_defect_type"]["stain"]["O-AUROC"] == 1.0
    for block in (metrics["in_distribution"], metrics["shifted"], *metrics["per_illumination"].values()):
        assert list(block) == ["illuminations", "per_class", "mean", "undefined", "counts", "num_images",
                               "per_defect_type"]


def test_a_block_is_the_evaluation_of_its_rows_alone(blocks, tmp_path):
    """Every value of a block (pixel metrics and bootstrap intervals too) equals evaluate_predictions on a
    predictions set that holds only the block's rows: fusion runs over the block's lights only."""
    _, metrics = blocks
    for name, lights in (("in_distribution", ("I01", "I02")), ("shifted", ("I03",))):
        write_predictions(tmp_path / name, lights, split=None)
        alone = evaluate_predictions(load_predictions(tmp_path / name), SETTINGS, 0.5)
        assert metrics[name] == {"illuminations": list(lights), **{k: alone[k] for k in metrics[name] if k in alone}}
        assert metrics["per_illumination"]["I03"] == metrics["shifted"]
    assert metrics["in_distribution"]["counts"]["Ring"]["views"] == 4  # fused over I01+I02, not one per image


def test_top_level_is_unchanged_by_a_split(blocks, tmp_path):
    _, metrics = blocks
    write_predictions(tmp_path, split=None)
    without = evaluate_predictions(load_predictions(tmp_path), SETTINGS, 0.5)
    assert {k: v for k, v in metrics.items() if k not in without} == {
        k: metrics[k] for k in ("illumination_split", "in_distribution", "shifted", "per_illumination")
    }
    assert json.dumps({k: metrics[k] for k in without}) == json.dumps(without)  # same values, same key order


@pytest.mark.parametrize(
    ("split", "message"),
    [
        ({"train": ["I01"]}, "expected {'train': [lights], 'heldout': [lights]}"),
        ({"train": ["I01"], "heldout": []}, "two non-empty lists"),
        ({"train": ["I01", "I03"], "heldout": ["I03"]}, "lists ['I03'] both as training and as held-out"),
        ({"train": ["I01"], "heldout": ["I09"]}, "names ['I09'], which no test image has"),
    ],
)
def test_a_bad_split_in_meta_is_one_line_naming_the_file(tmp_path, split, message):
    write_predictions(tmp_path, split=split)
    with pytest.raises(PredictionsError, match=re.escape(message)) as error:
        evaluate_predictions(load_predictions(tmp_path), SETTINGS)
    assert "meta.json: illumination_split" in str(error.value) and "\n" not in str(error.value)


class HeldOutLightData(SyntheticDataModule):
    def illumination_split(self) -> dict[str, list[str]]:
        return {"train": ["I01", "I02"], "heldout": ["I03"]}


def test_evaluator_stores_the_split_and_report_rebuilds_identical_metrics(tmp_path):
    torch.manual_seed(0)
    module = AnomalyModule(model=ToyAutoencoder(width=4, losses={"mse": ReconstructionMSE()}),
                           optimizer=partial(torch.optim.AdamW, lr=1e-3))
    evaluator = Evaluator(output_dir=str(tmp_path), bootstrap_samples=50, figures=False)
    trainer = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, callbacks=[evaluator])
    data = HeldOutLightData(test_objects=4, views=2, illuminations=3, batch_size=8)
    trainer.validate(module, datamodule=data, verbose=False)
    trainer.test(module, datamodule=data, verbose=False)
    meta = json.loads((tmp_path / "predictions" / "meta.json").read_text())
    assert meta["illumination_split"] == {"train": ["I01", "I02"], "heldout": ["I03"]}
    written = (tmp_path / "metrics.json").read_text()
    assert sorted(json.loads(written)["per_illumination"]) == ["I01", "I02", "I03"]
    report_run(tmp_path)
    assert (tmp_path / "metrics.json").read_text() == written


# --- tables and claims on hand-made job dirs ---------------------------------------------------------------

# O-AUROC of the one class per (method, seed): (in-distribution, shifted). By hand, the shifted drop
# is A -5/-4/-3, B -7/-7/-7, C -6/-8/-10 points, so the difference of differences is
# A vs B +2/+3/+4 (mean 3, t-interval ±4.303/√3 = ±2.48: holds), B vs A -2/-3/-4 (does not hold),
# A vs C +1/+4/+7 (mean 4, ±4.303·3/√3 = ±7.45: not resolved).
HAND = {
    "A": [(0.90, 0.85), (0.90, 0.86), (0.90, 0.87)],
    "B": [(0.80, 0.73), (0.80, 0.73), (0.80, 0.73)],
    "C": [(0.80, 0.74), (0.80, 0.72), (0.80, 0.70)],
}


def block_of(value: float) -> dict:
    return {"per_class": {"Ring": {"O-AUROC": value, "I-AUROC": value, "AUPRO": value}}, "mean": {}}


def make_sweep(sweep, names: dict[str, str] | None = None) -> None:
    for method, seeds in HAND.items():
        method = (names or {}).get(method, method)
        for seed, (in_dist, shifted) in enumerate(seeds):
            job = sweep / f"method={method},seed={seed}"
            (job / ".hydra").mkdir(parents=True)
            OmegaConf.save(OmegaConf.create({"seed": seed}), job / ".hydra" / "config.yaml")
            choices = {"hydra": {"runtime": {"choices": {"method": method}}}}
            OmegaConf.save(OmegaConf.create(choices), job / ".hydra" / "hydra.yaml")
            metrics = {
                **block_of((3 * in_dist + shifted) / 4), "illumination_split": {"train": ["I01"], "heldout": ["I04"]},
                "in_distribution": block_of(in_dist), "shifted": block_of(shifted),
                "per_illumination": {"I01": block_of(in_dist), "I04": block_of(shifted)},
            }
            (job / "metrics.json").write_text(json.dumps(metrics))


def test_difference_of_differences_claim_by_hand():
    ids = {m: {s: v[0] for s, v in enumerate(seeds)} for m, seeds in HAND.items()}
    shifted = {m: {s: v[1] for s, v in enumerate(seeds)} for m, seeds in HAND.items()}
    drop = {m: within_seed_difference(shifted[m], ids[m]) for m in HAND}
    claim = Claim("A", "B", block="shifted", minus_block="in_distribution")
    holds = check_claim(claim, drop["A"], drop["B"])
    assert [round(v, 9) for v in holds.differences.values()] == [2.0, 3.0, 4.0]
    assert holds.mean == pytest.approx(3.0) and holds.half_width == pytest.approx(4.302653 / 3**0.5, rel=1e-6)
    assert holds.verdict == HOLDS
    assert check_claim(Claim("B", "A"), drop["B"], drop["A"]).verdict == FAILS
    unresolved = check_claim(Claim("A", "C"), drop["A"], drop["C"])
    assert unresolved.mean == pytest.approx(4.0) and unresolved.verdict == OPEN


def test_comparison_table_reads_a_block_and_its_claims(tmp_path):
    make_sweep(tmp_path)
    claims = [
        {"target": "A", "reference": "B", "block": "shifted", "source": "C1"},
        {"target": "A", "reference": "B", "block": "shifted", "minus_block": "in_distribution", "source": "C2"},
        {"target": "B", "reference": "A", "block": "shifted", "minus_block": "in_distribution", "source": "C3"},
        {"target": "A", "reference": "C", "minus_block": "in_distribution", "source": "C4"},  # block: the table's
    ]
    ComparisonTable(name="shift", method_group="method", method_order=["A", "B", "C"], reference="B", target="A",
                    block="shifted", claims=claims).build(tmp_path)
    table = pd.read_csv(tmp_path / "shift.csv", keep_default_na=False).set_index("Category")
    assert table.loc["Ring", "A (O-AUROC/I-AUROC/AUPRO)"] == "86.0/86.0/86.0"  # the shifted block, not the top
    assert table.loc["Ring", "Improvement (A vs B)"] == "+13.0 / +13.0 / +13.0"
    claimed = pd.read_csv(tmp_path / "shift_claims.csv", keep_default_na=False).set_index("source")
    assert claimed["verdict"].to_dict() == {"C1": HOLDS, "C2": HOLDS, "C3": FAILS, "C4": OPEN}
    assert claimed.loc["C2", "paired differences (points)"] == "seed 0: +2.0, seed 1: +3.0, seed 2: +4.0"
    assert claimed.loc["C2", "mean [95 % t-interval]"] == "+3.0 [+0.5, +5.5]"
    assert claimed.loc["C4", "claim"] == "(A − C) on shifted − on in_distribution ≥ +0.0 O-AUROC"
    assert claimed.loc["C1", "claim"] == "A − B ≥ +0.0 O-AUROC on shifted"
    ComparisonTable(name="in", method_group="method", block="in_distribution").build(tmp_path)
    ids = pd.read_csv(tmp_path / "in.csv", keep_default_na=False).set_index("Category")
    assert ids.loc["Ring", "A (O-AUROC/I-AUROC/AUPRO)"] == "90.0/90.0/90.0"


def test_per_illumination_table_and_a_missing_block(tmp_path):
    make_sweep(tmp_path)
    ComparisonTable(name="lights", method_group="method", method_order=["A", "B", "C"], reference="B", target="A",
                    rows="illuminations").build(tmp_path)
    table = pd.read_csv(tmp_path / "lights.csv", keep_default_na=False).set_index("Illumination")
    assert list(table.index) == ["I01 (train)", "I04 (held out)", "runs"]
    assert table.loc["I04 (held out)", "C (O-AUROC/I-AUROC/AUPRO)"] == "72.0/72.0/72.0"
    assert table.loc["I01 (train)", "Improvement (A vs B)"] == "+10.0 / +10.0 / +10.0"
    assert table.loc["runs", "B (O-AUROC/I-AUROC/AUPRO)"] == "3/3"
    with pytest.raises(ConfigError, match=r"block='per_illumination.I07': .*metrics.json has no such block"):
        ComparisonTable(name="x", method_group="method", block="per_illumination.I07").build(tmp_path)


def test_the_light_shift_experiment_writes_its_tables_and_claims(tmp_path):
    """The experiment's own hydra.callbacks, rebuilt as task=report does (through the stored-config gate)."""
    make_sweep(tmp_path, {"A": "pico_full", "B": "pico_no_stage1", "C": "dinomaly"})
    callbacks = OmegaConf.load("conf/experiment/light_shift.yaml").hydra.callbacks
    OmegaConf.save(OmegaConf.create({"hydra": {"callbacks": callbacks}}), tmp_path / "multirun.yaml")
    written = {p.name for p in report_sweep(tmp_path)}
    for name in ("light_shift", "light_shift_claims", "light_shift_in_distribution", "light_shift_per_illumination"):
        assert {f"{name}.md", f"{name}.csv", f"{name}.tex"} <= written
    claims = pd.read_csv(tmp_path / "light_shift_claims.csv", keep_default_na=False)
    # C1 shifted +12/+13/+14, C2 the drops +2/+3/+4, C3 against Dinomaly +1/+4/+7, C4 shifted +11/+14/+17
    assert [c[:2] for c in claims["source"]] == ["C1", "C2", "C3", "C4"]
    assert claims["verdict"].tolist() == [HOLDS, HOLDS, OPEN, HOLDS]
    assert claims["claim"][1] == ("(PiCo (d) full − PiCo (f) − Stage I) on shifted − on in_distribution "
                                  "≥ +0.0 O-AUROC")
    lights = pd.read_csv(tmp_path / "light_shift_per_illumination.csv", keep_default_na=False)
    assert lights["Illumination"].tolist() == ["I01 (train)", "I04 (held out)", "runs"]
