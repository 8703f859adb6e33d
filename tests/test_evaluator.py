"""The evaluator callback in a real Lightning test loop; metrics recomputed outside the framework."""

from __future__ import annotations

import json
import logging
from functools import partial

import lightning as L
import numpy as np
import pandas as pd
import pytest
import torch
import torch.nn.functional as F
from scipy import ndimage
from sklearn.metrics import roc_auc_score

from pico_lab.data.synthetic import SyntheticDataModule
from pico_lab.evaluation.evaluate import EvaluationSettings, evaluate_predictions
from pico_lab.evaluation.evaluator import Evaluator
from pico_lab.evaluation.npy_stream import NpyStreamWriter
from pico_lab.evaluation.predictions import PredictionWriter, load_predictions, merge_shards
from pico_lab.evaluation.smoothing import gaussian_smooth
from pico_lab.metrics import MetricInputError
from pico_lab.models.module import AnomalyModule
from pico_lab.models.toy import ReconstructionMSE, ToyAutoencoder


def make_module(model: ToyAutoencoder | None = None) -> AnomalyModule:
    torch.manual_seed(0)
    model = model or ToyAutoencoder(width=4, losses={"mse": ReconstructionMSE()})
    return AnomalyModule(model=model, optimizer=partial(torch.optim.AdamW, lr=1e-3))


def run_test(tmp_path, module: AnomalyModule, **evaluator_args) -> Evaluator:
    evaluator = Evaluator(output_dir=str(tmp_path), bootstrap_samples=200, **evaluator_args)
    trainer = L.Trainer(
        accelerator="cpu",
        devices=1,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        callbacks=[evaluator],
    )
    datamodule = SyntheticDataModule(test_objects=6, views=4, illuminations=3, batch_size=7)
    trainer.validate(module, datamodule=datamodule, verbose=False)  # fixes image_threshold
    trainer.test(module, datamodule=datamodule, verbose=False)
    return evaluator


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    module = make_module()  # untrained: the numbers are not trivially perfect
    evaluator = run_test(out, module)
    return out, evaluator, float(module.image_threshold)


def test_writes_metrics_tables_and_predictions(run_dir):
    out, evaluator, threshold = run_dir
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics == evaluator.metrics
    assert sorted(metrics["per_class"]) == ["stripes", "waves"]
    for section in (metrics["per_class"]["stripes"], metrics["mean"]):
        for key in ("O-AUROC", "I-AUROC", "P-AUROC", "AUPRO", "AUPRO-legacy", "image-AUROC", "pixel-AUROC"):
            assert 0.0 <= section[key] <= 1.0, key
        assert section["O-AUROC_ci_low"] <= section["O-AUROC"] <= section["O-AUROC_ci_high"]
        assert {"accuracy", "TPR", "TNR"} <= set(section)
    assert metrics["threshold"] == pytest.approx(threshold) and np.isfinite(threshold)
    assert metrics["counts"]["stripes"] == {
        "images": 72,
        "anomalous_images": 18,
        "objects": 6,
        "anomalous_objects": 3,
        "views": 24,
        "anomalous_views": 6,
    }
    table = pd.read_csv(out / "metrics_per_class.csv", index_col="class")
    assert list(table.index) == ["stripes", "waves", "mean"]
    assert table.loc["mean", "AUPRO"] == pytest.approx(metrics["mean"]["AUPRO"])
    markdown = (out / "metrics_per_class.md").read_text()
    assert "| stripes" in markdown and "O-AUROC" in markdown and "[" in markdown
    maps = np.load(out / "predictions" / "maps.npy", mmap_mode="r")
    assert maps.shape == (144, 32, 32) and maps.dtype == np.float16  # synthetic masks are 32x32


def test_metrics_recomputed_outside_the_framework(run_dir):
    """Only numpy, pandas and sklearn on the documented files reproduce metrics.json."""
    out, _, threshold = run_dir
    pred = out / "predictions"
    table = pd.read_csv(pred / "predictions.csv", dtype={"object": str, "view": str}, keep_default_na=False)
    maps = np.load(pred / "maps.npy").astype(np.float32)
    n, h, w = maps.shape
    masks = np.unpackbits(np.load(pred / "masks.npy"), axis=1, count=h * w).reshape(n, h, w).astype(bool)
    metrics = json.loads((out / "metrics.json").read_text())["per_class"]
    for category, rows in table.groupby("category"):
        got = metrics[category]
        assert got["image-AUROC"] == pytest.approx(roc_auc_score(rows["label"], rows["pred_score"]), abs=1e-9)
        objects = rows.groupby("object").agg(score=("pred_score", "mean"), label=("object_label", "max"))
        assert got["O-AUROC"] == pytest.approx(roc_auc_score(objects["label"], objects["score"]), abs=1e-9)
        views = rows.groupby(["object", "view"])
        fused = views.agg(score=("pred_score", "mean"), label=("label", "max"))
        assert got["I-AUROC"] == pytest.approx(roc_auc_score(fused["label"], fused["score"]), abs=1e-9)
        fused_maps = np.stack([maps[idx["index"]].mean(0) for _, idx in views])
        fused_masks = np.stack([masks[idx["index"]].any(0) for _, idx in views])
        assert got["P-AUROC"] == pytest.approx(roc_auc_score(fused_masks.ravel(), fused_maps.ravel()), abs=1e-9)
        pixel = roc_auc_score(masks[rows["index"]].ravel(), maps[rows["index"]].ravel())
        assert got["pixel-AUROC"] == pytest.approx(pixel, abs=1e-9)
        predicted = rows["pred_score"] > threshold
        assert got["accuracy"] == pytest.approx(float((predicted == rows["label"].astype(bool)).mean()))


def test_reloaded_predictions_rebuild_the_same_metrics(run_dir):
    out, evaluator, threshold = run_dir
    again = evaluate_predictions(load_predictions(out / "predictions"), evaluator.settings, threshold)
    assert again["per_class"] == evaluator.metrics["per_class"]
    assert again["mean"] == evaluator.metrics["mean"]


class WrongSizeToy(ToyAutoencoder):
    def predict(self, batch):
        out = super().predict(batch)
        return {**out, "anomaly_map": F.interpolate(out["anomaly_map"], size=16)}


def test_map_mask_size_mismatch_fails_clearly(tmp_path):
    module = make_module(WrongSizeToy(width=4, losses={"mse": ReconstructionMSE()}))
    with pytest.raises(MetricInputError, match=r"anomaly_map is \(16, 16\) but mask is \(32, 32\)"):
        run_test(tmp_path, module)


def test_optional_smoothing_is_scipy_gaussian():
    maps = np.random.default_rng(0).random((3, 20, 20)).astype(np.float32)
    smoothed = gaussian_smooth(maps, sigma=4.0)
    for raw, got in zip(maps, smoothed):
        np.testing.assert_allclose(got, ndimage.gaussian_filter(raw, sigma=4), rtol=1e-5, atol=1e-6)
    assert gaussian_smooth(maps, 0.0) is maps


def _outputs(names: list[str], objects: list[str], labels: list[int], size: int = 8, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    n = len(names)
    masks = np.zeros((n, 1, size, size), np.float32)
    for i, lab in enumerate(labels):
        masks[i, 0, 2:4, 2:5] = lab
    return {
        "anomaly_map": torch.from_numpy(rng.random((n, 1, size, size)).astype(np.float32) + masks),
        "mask": torch.from_numpy(masks),
        "pred_score": torch.from_numpy(rng.random(n) + np.asarray(labels)),
        "uncertainty": torch.zeros(n),
        "label": torch.tensor(labels),
        "object_label": torch.tensor([int(o.startswith("NG")) for o in objects]),
        "category": ["Ring"] * n,
        "object": objects,
        "view": ["A000"] * n,
        "illumination": [f"I{i:02d}" for i in range(n)],
        "path": names,
        "mask_path": [""] * n,
    }


def test_merge_shards_drops_sampler_duplicates_and_keeps_rows_aligned(tmp_path):
    a = _outputs(["p0", "p2", "p4"], ["007", "NG_1", "007"], [0, 1, 0], seed=1)
    b = _outputs(["p1", "p3", "p0"], ["007", "NG_1", "007"], [0, 1, 0], seed=2)
    b["illumination"][2] = a["illumination"][0]  # p0 again: the distributed sampler's padding
    for name, outputs in (("r0", a), ("r1", b)):
        writer = PredictionWriter(tmp_path / name)
        writer.append(outputs)
        writer.close({"image_threshold": None})
    dropped = merge_shards([tmp_path / "r0", tmp_path / "r1"], tmp_path / "merged")
    merged = load_predictions(tmp_path / "merged")
    assert dropped == 1 and len(merged.table) == 5 and not (tmp_path / "r0").exists()
    assert merged.table["path"].tolist() == ["p0", "p2", "p4", "p1", "p3"]
    assert merged.table["object"].tolist()[0] == "007"  # string columns stay strings
    expected = np.concatenate([a["anomaly_map"][:, 0].numpy(), b["anomaly_map"][:2, 0].numpy()]).astype(np.float16)
    np.testing.assert_array_equal(merged.maps, expected)
    np.testing.assert_array_equal(merged.masks(np.arange(5)), expected > 1)


def test_undefined_class_is_null_and_left_out_of_the_mean(tmp_path, caplog):
    good = _outputs(["g0", "g1", "g2", "g3"], ["Good_1", "Good_1", "NG_2", "NG_2"], [0, 0, 1, 0])
    normal_only = _outputs(["h0", "h1"], ["Good_3", "Good_4"], [0, 0], seed=3)
    normal_only["category"] = ["Tube"] * 2
    writer = PredictionWriter(tmp_path)
    writer.append(good)
    writer.append(normal_only)
    writer.close()
    with caplog.at_level(logging.WARNING):
        metrics = evaluate_predictions(load_predictions(tmp_path), EvaluationSettings(bootstrap_samples=50))
    assert metrics["per_class"]["Tube"]["O-AUROC"] is None
    assert metrics["per_class"]["Tube"]["AUPRO"] is None
    assert metrics["undefined"]["O-AUROC"] == ["Tube"]
    assert metrics["mean"]["O-AUROC"] == metrics["per_class"]["Ring"]["O-AUROC"]
    assert "undefined" in caplog.text


def test_npy_stream_round_trip(tmp_path):
    writer = NpyStreamWriter(tmp_path / "x.npy", np.float16, (3, 5))
    blocks = [np.random.default_rng(i).random((k, 3, 5)) for i, k in enumerate((4, 1, 7))]
    for block in blocks:
        writer.append(block)
    writer.close()
    np.testing.assert_array_equal(np.load(tmp_path / "x.npy"), np.concatenate(blocks).astype(np.float16))
    other = NpyStreamWriter(tmp_path / "y.npy", np.uint8, (2,))
    with pytest.raises(ValueError, match="rows of shape"):
        other.append(np.zeros((1, 3)))
    other.close()
    assert np.load(tmp_path / "y.npy").shape == (0, 2)


def test_incomplete_predictions_directory_names_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="predictions.csv is missing"):
        load_predictions(tmp_path)


def test_settings_keys_are_checked_in_one_line():
    """The evaluator's YAML keys are EvaluationSettings' fields: a typo or a wrong type names the key."""
    from pico_lab.errors import ConfigError

    with pytest.raises(ConfigError, match=r"^callbacks\.evaluator\.pixle is not an evaluation setting "
                                          r"\(did you mean 'pixel'\?\)"):
        Evaluator(output_dir="unused", pixle=False)
    with pytest.raises(ConfigError, match=r"^callbacks\.evaluator\.fpr_limit='0.3' is a str; expected float$"):
        Evaluator(output_dir="unused", fpr_limit="0.3")
    assert Evaluator(output_dir="unused", fpr_limit=1, seed=3).settings == EvaluationSettings(fpr_limit=1, seed=3)


def test_every_committed_evaluator_config_still_builds():
    """The ``callbacks.evaluator`` node of every committed run builds the settings it recorded."""
    from pathlib import Path

    import yaml

    configs = sorted((Path(__file__).resolve().parents[1] / "outputs" / "reference").rglob(".hydra/config.yaml"))
    assert configs, "no committed run"
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    for path in configs:
        node = yaml.load(path.read_text(), Loader=loader)["callbacks"]["evaluator"]
        node.pop("_target_")
        node["seed"] = 0  # ${seed}: the run's own seed, resolved against the whole config
        evaluator = Evaluator(**node)
        assert evaluator.settings == EvaluationSettings(**{k: node[k] for k in EvaluationSettings.__dataclass_fields__
                                                           if k in node}), path


def test_the_task_draws_the_run_figures_after_the_evaluator(tmp_path):
    """build_trainer puts a RunFigures after each evaluator with figures on; it writes the figures task=report
    draws, from the predictions the evaluator wrote."""
    from pico_lab.reports.run_figures import RunFigures, with_run_figures

    drawing, quiet = Evaluator(output_dir=str(tmp_path)), Evaluator(output_dir=str(tmp_path), figures=False)
    callbacks = with_run_figures([quiet, drawing])
    assert callbacks[:2] == [quiet, drawing] and len(callbacks) == 3 and isinstance(callbacks[2], RunFigures)
    assert callbacks[2].evaluator is drawing
    trainer = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False,
                        callbacks=with_run_figures([Evaluator(output_dir=str(tmp_path), bootstrap_samples=0)]))
    datamodule = SyntheticDataModule(test_objects=4, views=2, illuminations=2, batch_size=8)
    trainer.test(make_module(), datamodule=datamodule, verbose=False)
    assert (tmp_path / "metrics.json").is_file()
    assert (tmp_path / "qualitative.png").stat().st_size > 1000 and (tmp_path / "roc.png").is_file()
