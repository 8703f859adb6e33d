"""PatchCore's parts against hand-made answers, its checkpoint round trip, and per-defect-type metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from sklearn.metrics import roc_auc_score
from torch import nn

from baselines.patchcore.coreset import greedy_coreset, sparse_random_projection
from baselines.patchcore.model import PatchCore, adaptive_pool_matrix, reweighted_scores
from baselines.patchcore.search import nearest_neighbors
from pico_lab.evaluation.evaluate import EvaluationSettings, evaluate_defect_types
from pico_lab.evaluation.predictions import PredictionWriter, load_predictions


def test_coreset_takes_one_point_per_cluster_whatever_the_start():
    # two tight clusters 100 apart and one outlier: three greedy centres cover one each, from any start
    rng = np.random.default_rng(0)
    cluster_a = rng.normal(0, 0.05, (6, 2))
    cluster_b = rng.normal(0, 0.05, (6, 2)) + [100.0, 0.0]
    points = torch.tensor(np.concatenate([cluster_a, cluster_b, [[0.0, 50.0]]]), dtype=torch.float32)
    for seed in range(8):
        chosen = greedy_coreset(points, 3, projection_dim=None, generator=torch.Generator().manual_seed(seed)).tolist()
        groups = sorted(0 if i < 6 else 1 if i < 12 else 2 for i in chosen)
        assert groups == [0, 1, 2], (seed, chosen)


def test_coreset_order_on_a_line():
    # 1-D points {0, 1, 2, 9, 10}; seed 0 draws the start 10 (index 4). Then the farthest point is 0,
    # then 2 (distance 2 to {0, 10}), then 1 and 9 tie at distance 1: the lower index (1) goes first.
    points = torch.tensor([[0.0], [1.0], [2.0], [9.0], [10.0]])
    assert int(torch.randint(5, (1,), generator=torch.Generator().manual_seed(0))) == 4
    chosen = greedy_coreset(points, 4, projection_dim=None, generator=torch.Generator().manual_seed(0))
    assert chosen.tolist() == [4, 0, 2, 1]
    assert greedy_coreset(points, 9, projection_dim=None).tolist() == [0, 1, 2, 3, 4]  # count >= N: all


def test_sparse_projection_keeps_distances_on_average():
    generator = torch.Generator().manual_seed(0)
    projection = sparse_random_projection(384, 128, generator)
    assert projection.shape == (384, 128) and (projection == 0).float().mean() > 0.8
    x = torch.randn(200, 384, generator=generator)
    ratio = torch.pdist(x @ projection) / torch.pdist(x)
    assert 0.9 < float(ratio.pow(2).mean()) < 1.1


def test_channel_pool_matrix_equals_adaptive_avg_pool():
    x = torch.randn(5, 768)
    for out in (384, 100, 768):
        expected = torch.nn.functional.adaptive_avg_pool1d(x[:, None], out)[:, 0]
        torch.testing.assert_close(x @ adaptive_pool_matrix(768, out), expected)


def test_chunked_search_equals_unchunked_and_cdist():
    generator = torch.Generator().manual_seed(1)
    queries, bank = torch.randn(50, 16, generator=generator), torch.randn(30, 16, generator=generator)
    small = nearest_neighbors(queries, bank, k=3, chunk_size=7)
    whole = nearest_neighbors(queries, bank, k=3, chunk_size=10_000)
    torch.testing.assert_close(small[0], whole[0])
    assert torch.equal(small[1], whole[1])
    reference = torch.cdist(queries.double(), bank.double()).topk(3, dim=1, largest=False)
    torch.testing.assert_close(whole[0].double(), reference.values, atol=1e-5, rtol=1e-5)
    assert torch.equal(whole[1], reference.indices)


def test_reweighting_on_a_toy_bank():
    # bank {0, 1, 3} in 1-D; the image's worst patch is 5: s* = |5 - 3| = 2, N_2(3) = {3, 1},
    # w = 1 - e^2 / (e^|5-3| + e^|5-1|) = 1 - e^2 / (e^2 + e^4)
    bank = torch.tensor([[0.0], [1.0], [3.0]])
    patches = torch.tensor([[[0.0], [5.0]]])
    distance, index = nearest_neighbors(patches[0], bank, k=1)
    score = reweighted_scores(patches, distance.T, index.T, bank, num_neighbors=2)
    expected = 2.0 * (1.0 - math.exp(2) / (math.exp(2) + math.exp(4)))
    assert score.item() == pytest.approx(expected, rel=1e-5)
    assert reweighted_scores(patches, distance.T, index.T, bank, num_neighbors=1).item() == pytest.approx(2.0)


class TinyCNN(nn.Module):
    """A stand-in frozen CNN pyramid: two levels (stride 1 and 2) of 4 channels."""

    kind, layers, out_channels = "cnn", [0, 1], [4, 4]

    def __init__(self) -> None:
        super().__init__()
        torch.manual_seed(0)
        self.a, self.b = nn.Conv2d(3, 4, 3, padding=1), nn.Conv2d(3, 4, 3, stride=2, padding=1)
        self.requires_grad_(False)

    def forward(self, x):
        return [self.a(x), self.b(x)]


def tiny_patchcore(**kwargs) -> PatchCore:
    return PatchCore(TinyCNN(), feature_groups=[[0], [1]], embed_dim=None, input_size=None, coreset_ratio=0.25,
                     num_neighbors=3, **kwargs)


def batches(categories=("Cube", "Ring"), n=3, size=8, seed=0):
    generator = torch.Generator().manual_seed(seed)
    return [{"image": torch.rand(n, 3, size, size, generator=generator), "category": [c] * n} for c in categories]


def test_fit_builds_one_bank_per_class_and_round_trips_with_weights_only(tmp_path):
    model = tiny_patchcore()
    model.fit(batches())
    assert model.bank_classes == ["Cube", "Ring"]
    assert [len(model.bank(c)) for c in ("Cube", "Ring")] == [math.ceil(0.25 * 3 * 64)] * 2
    test = {**batches(seed=1)[0], "category": ["Cube", "Ring", "Cube"]}
    before = model.predict(test)
    torch.save(model.state_dict(), tmp_path / "bank.pt")
    fresh = tiny_patchcore()
    fresh.load_state_dict(torch.load(tmp_path / "bank.pt", weights_only=True), strict=True)
    after = fresh.predict(test)
    assert fresh.bank_classes == ["Cube", "Ring"]
    for key in ("anomaly_map", "pred_score", "uncertainty"):
        torch.testing.assert_close(before[key], after[key])
    with pytest.raises(KeyError, match="no memory bank for class 'Tube'"):
        model.predict({**test, "category": ["Tube"] * 3})


def test_unified_bank_and_determinism():
    one = tiny_patchcore(unified=True, seed=3)
    one.fit(batches())
    two = tiny_patchcore(unified=True, seed=3)
    two.fit(batches())
    assert one.bank_classes == ["all"] and torch.equal(one.memory_bank, two.memory_bank)
    three = tiny_patchcore(unified=True, seed=4)
    three.fit(batches())
    assert not torch.equal(one.memory_bank, three.memory_bank)


def _objects(category: str, kinds: dict[str, str], good: list[str], scores: dict[str, float]) -> dict:
    names = list(kinds) + good
    n = len(names)
    labels = [int(o in kinds) for o in names]
    masks = torch.zeros(n, 1, 8, 8)
    masks[torch.tensor(labels, dtype=torch.bool), 0, 2:4, 2:5] = 1
    return {
        "anomaly_map": torch.rand(n, 1, 8, 8, generator=torch.Generator().manual_seed(0)) + masks,
        "mask": masks,
        "pred_score": torch.tensor([scores[o] for o in names]),
        "uncertainty": torch.zeros(n),
        "label": torch.tensor(labels),
        "object_label": torch.tensor(labels),
        "category": [category] * n,
        "object": names,
        "view": ["A000"] * n,
        "illumination": ["I01"] * n,
        "path": [f"{category}/{o}" for o in names],
        "mask_path": [""] * n,
    }


def test_per_defect_type_metrics_on_known_types(tmp_path):
    # Cube: both crack objects score above every good one, the stain below; Ring: its crack below its good one
    writer = PredictionWriter(tmp_path)
    writer.append(_objects("Cube", {"n1": "crack", "n2": "crack", "n3": "stain"}, ["g1", "g2"],
                           {"n1": 0.9, "n2": 0.8, "n3": 0.1, "g1": 0.5, "g2": 0.4}))
    writer.append(_objects("Ring", {"r1": "crack"}, ["h1"], {"r1": 0.45, "h1": 0.6}))
    writer.close()
    types = {("Cube", "n1"): "crack", ("Cube", "n2"): "crack", ("Cube", "n3"): "stain", ("Ring", "r1"): "crack"}
    result = evaluate_defect_types(load_predictions(tmp_path), types, EvaluationSettings(bootstrap_samples=50))
    assert sorted(result) == ["crack", "stain"]
    # crack, within class: Cube 1.0 (2 NG objects), Ring 0.0 (1 NG object) -> weighted 2/3
    assert result["crack"]["O-AUROC"] == pytest.approx(2 / 3)
    assert result["crack"]["classes"] == ["Cube", "Ring"]
    assert (result["crack"]["ng_objects"], result["crack"]["good_objects"]) == (3, 3)
    # pooled: the crack objects {0.9, 0.8, 0.45} against every good object of both classes {0.5, 0.4, 0.6}
    pooled = roc_auc_score([1, 1, 1, 0, 0, 0], [0.9, 0.8, 0.45, 0.5, 0.4, 0.6])
    assert result["crack"]["O-AUROC-pooled"] == pytest.approx(pooled)
    # stain occurs in Cube only: its NG object against Cube's two good objects, and it scores below both
    assert result["stain"]["O-AUROC"] == 0.0 and result["stain"]["good_objects"] == 2
    assert result["crack"]["O-AUROC_ci_low"] <= 2 / 3 <= result["crack"]["O-AUROC_ci_high"]
    assert result["crack"]["AUPRO"] is not None and result["crack"]["I-AUROC"] is not None


@pytest.fixture(scope="module")
def patchcore_run(tmp_path_factory):
    """``python -m pico_lab model=patchcore`` on a tiny M2AD-layout set whose manifest records defect types."""
    import json

    from conftest import run_cli
    from test_data_m2ad import make_m2ad

    root = tmp_path_factory.mktemp("patchcore")
    data = make_m2ad(root / "M2AD")
    objects = [
        {"category": c, "object": f"{i:03d}", "status": "NG", "defect": {"type": "crack" if i % 2 else "stain"}}
        for c in ("Cube", "Ring") for i in (7, 8, 9)
    ]
    (data / "manifest.json").write_text(json.dumps({"objects": objects}))
    args = [f"data.root={data}", "data.image_size=28", "data.mask_size=24", "data.num_workers=0",
            "data.val_fraction=0.3", "model.input_size=28", "trainer.precision=32-true", f"paths.root_dir={root}"]
    result = run_cli("model=patchcore", "data=m2ad", *args)
    assert result.returncode == 0, result.stderr[-3000:]
    (ckpt,) = root.rglob("last.ckpt")
    return root, ckpt, args


@pytest.mark.slow
def test_patchcore_fits_without_optimiser_and_reports_defect_types(patchcore_run):
    import json

    from conftest import run_cli

    root, ckpt, _ = patchcore_run
    metrics = json.loads(next(root.rglob("metrics.json")).read_text())
    assert sorted(metrics["per_class"]) == ["Cube", "Ring"] and metrics["mean"]["O-AUROC"] is not None
    assert sorted(metrics["per_defect_type"]) == ["crack", "stain"]
    assert metrics["per_defect_type"]["crack"]["ng_objects"] == 4  # objects 007 and 009 of both classes
    assert "Per defect type" in next(root.rglob("metrics_per_class.md")).read_text()
    run = next(root.rglob("metrics.json")).parent
    result = run_cli("task=report", f"run={run}", f"paths.root_dir={root}")
    assert result.returncode == 0, result.stderr[-3000:]
    rebuilt = json.loads((run / "metrics.json").read_text())  # from the saved predictions alone
    crack = metrics["per_defect_type"]["crack"]["O-AUROC"]
    assert rebuilt["per_defect_type"]["crack"]["O-AUROC"] == pytest.approx(crack)
    state = torch.load(ckpt, weights_only=True)
    assert state["state_dict"]["model.memory_bank"].shape[0] > 0 and state["global_step"] == 0
    assert not any(state.get("optimizer_states") or [])  # no optimiser ran


@pytest.mark.slow
def test_patchcore_checkpoint_tests_predicts_and_exports(patchcore_run, tmp_path):
    import json

    import cv2
    import onnxruntime as ort
    from conftest import run_cli

    from pico_lab.tasks.export import export_onnx

    root, ckpt, args = patchcore_run
    trained = json.loads(next(root.rglob("metrics.json")).read_text())["mean"]["O-AUROC"]
    out = tmp_path / "test"
    result = run_cli("task=test", "model=patchcore", "data=m2ad", f"ckpt={ckpt}", *args, f"hydra.run.dir={out}")
    assert result.returncode == 0, result.stderr[-3000:]
    assert json.loads((out / "metrics.json").read_text())["mean"]["O-AUROC"] == pytest.approx(trained)

    image = next((root / "M2AD" / "Cube" / "NG").rglob("*.png"))
    result = run_cli("task=predict", f"ckpt={ckpt}", f"input={image}", f"paths.root_dir={tmp_path}")
    assert result.returncode != 0 and "category=NAME" in result.stderr  # two banks: which class?
    result = run_cli("task=predict", f"ckpt={ckpt}", f"input={image}", "category=Cube", f"paths.root_dir={tmp_path}",
                     f"hydra.run.dir={tmp_path / 'predict'}")
    assert result.returncode == 0, result.stderr[-3000:]
    assert cv2.imread(str(next((tmp_path / "predict" / "overlays").glob("*.png")))) is not None

    wrapper, example = export_onnx(ckpt, tmp_path / "model.onnx", category="Cube")
    with torch.no_grad():
        expected = [t.numpy() for t in wrapper(example)]
    session = ort.InferenceSession(str(tmp_path / "model.onnx"), providers=["CPUExecutionProvider"])
    got = session.run(None, {"image": example.numpy()})
    for a, b in zip(got, expected):
        assert a.shape == b.shape and np.abs(a - b).max() < 1e-3
