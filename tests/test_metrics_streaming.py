"""Streaming and DDP: the same numbers from 1 batch, 37 batches, or two gloo processes; bad batches."""

from __future__ import annotations

import json
import os
import socket
import warnings

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from pico_lab.metrics import AUPRO, EvaluationSettings, MetricInputError, PixelAUROC, m2ad_suite


def m2ad_like(seed: int = 0, objects: int = 6, views: int = 4, illuminations: int = 3, size: int = 16) -> dict:
    """A random M2AD-like set: half the objects defective, a square defect on every other view."""
    rng = np.random.default_rng(seed)
    rows = [(o, v, i) for o in range(objects) for v in range(views) for i in range(illuminations)]
    n = len(rows)
    masks = np.zeros((n, 1, size, size), dtype=np.float32)
    maps = rng.random((n, 1, size, size)).astype(np.float32)
    for k, (o, v, _) in enumerate(rows):
        if o % 2 and v % 2 == 0:
            y, x = rng.integers(0, size - 4, 2)
            masks[k, 0, y : y + 4, x : x + 4] = 1
            maps[k, 0, y : y + 4, x : x + 4] += rng.uniform(0.0, 1.0)
    label = masks.reshape(n, -1).max(1).astype(int)
    return {
        "category": ["Cube"] * n,
        "object": [f"{'NG' if o % 2 else 'Good'}_{o:03d}" for o, _, _ in rows],
        "view": [f"A{30 * v:03d}" for _, v, _ in rows],
        "illumination": [f"I{i + 1:02d}" for _, _, i in rows],
        "label": torch.from_numpy(label),
        "object_label": torch.tensor([o % 2 for o, _, _ in rows]),
        "pred_score": torch.from_numpy(maps.reshape(n, -1).max(1) + 0.1 * rng.random(n)),
        "anomaly_map": torch.from_numpy(maps),
        "mask": torch.from_numpy(masks),
    }


def split(batch: dict, index: np.ndarray) -> dict:
    return {k: (v[torch.from_numpy(index)] if torch.is_tensor(v) else [v[i] for i in index]) for k, v in batch.items()}


def suite():
    return m2ad_suite(EvaluationSettings(bootstrap_samples=200), threshold=0.9)


def compute_quietly(metric) -> dict:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return metric.compute()


def test_one_batch_or_37_batches_give_identical_numbers():
    data = m2ad_like()
    n = len(data["pred_score"])
    whole = suite()
    whole.update(data)
    streamed = suite()
    order = np.random.default_rng(1).permutation(n)  # shuffled, uneven batches
    for part in np.array_split(order, 37):
        streamed.update(split(data, part))
    expected = compute_quietly(whole)
    assert set(expected) >= {"O-AUROC", "I-AUROC", "P-AUROC", "AUPRO", "AUPRO-legacy", "accuracy", "I-AUROC_ci_low"}
    assert compute_quietly(streamed) == expected


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_worker(rank: int, world: int, port: int, out: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=world)
    try:
        data = m2ad_like()
        index = np.arange(len(data["pred_score"]))[rank::world]
        metric = suite()
        for part in np.array_split(index, 3 + rank):  # different batch counts per rank
            metric.update(split(data, part))
        result = compute_quietly(metric)  # torchmetrics syncs the cat states across ranks here
        if rank == 0:
            with open(out, "w") as f:
                json.dump(result, f)
    finally:
        dist.destroy_process_group()


@pytest.mark.slow
def test_states_sync_across_two_gloo_processes(tmp_path):
    out = tmp_path / "ddp.json"
    mp.spawn(_ddp_worker, args=(2, _free_port(), str(out)), nprocs=2, join=True)
    single = suite()
    single.update(m2ad_like())
    assert json.loads(out.read_text()) == pytest.approx(compute_quietly(single), abs=1e-12)


def test_map_mask_size_mismatch_is_an_error():
    data = m2ad_like()
    data["mask"] = torch.nn.functional.interpolate(data["mask"], size=8)
    with pytest.raises(MetricInputError, match=r"anomaly_map has shape .* but mask has shape"):
        PixelAUROC().update(data)


@pytest.mark.parametrize("field", ["pred_score", "anomaly_map"])
def test_non_finite_batch_is_an_error(field):
    data = m2ad_like()
    data[field] = data[field].clone().double() if field == "pred_score" else data[field].clone()
    data[field].view(-1)[3] = float("nan")
    with pytest.raises(MetricInputError, match="NaN/inf"):
        suite().update(data)


def test_float16_overflow_is_reported_not_silently_inf():
    data = m2ad_like()
    data["anomaly_map"] = data["anomaly_map"] * 1e6
    with pytest.raises(MetricInputError, match="float16"):
        AUPRO().update(data)
    metric = AUPRO(map_dtype="float32")
    metric.update(data)
    assert 0.0 <= metric.compute()["AUPRO"] <= 1.0


def test_missing_field_names_the_metric():
    data = m2ad_like()
    del data["view"]
    with pytest.raises(KeyError, match="AUPRO reads batch fields"):
        AUPRO().update(data)


def test_compute_before_update_is_an_error():
    with pytest.raises(MetricInputError, match="before any update"):
        compute_quietly(PixelAUROC())
