"""Memory handed back between phases: no predictions file stays mapped, no optimiser state into testing."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import torch
from torch import nn

from pico_lab.evaluation.evaluate import evaluate_predictions
from pico_lab.evaluation.predictions import PredictionWriter, load_predictions
from pico_lab.memory import release_training_state
from tests.test_evaluator import _outputs


def _mapped(path: Path) -> bool:
    return str(path.resolve()) in Path("/proc/self/maps").read_text()


def test_evaluation_leaves_no_predictions_file_mapped(tmp_path) -> None:
    writer = PredictionWriter(tmp_path)
    writer.append(_outputs([f"p{i}" for i in range(6)], ["007"] * 3 + ["NG_1"] * 3, [0, 0, 0, 1, 1, 1]))
    writer.close()
    predictions = load_predictions(tmp_path)
    metrics = evaluate_predictions(predictions)
    assert metrics["mean"]["O-AUROC"] is not None
    assert predictions.maps.shape == (6, 8, 8)  # readable on demand ...
    assert not _mapped(tmp_path / "maps.npy") and not _mapped(tmp_path / "masks.npy")  # ... mapped only meanwhile


def test_release_training_state_drops_moments_and_gradients() -> None:
    module = nn.Sequential(nn.Linear(4, 8), nn.GELU(), nn.Linear(8, 1))
    optimizer = torch.optim.AdamW(module.parameters(), lr=1e-3)
    module(torch.randn(5, 4)).square().mean().backward()
    optimizer.step()
    assert len(optimizer.state) == 4 and all(p.grad is not None for p in module.parameters())
    release_training_state(SimpleNamespace(optimizers=[optimizer]), module)
    assert len(optimizer.state) == 0 and all(p.grad is None for p in module.parameters())
