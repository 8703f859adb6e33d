"""Numerics check of the throughput issue's item 2 (a change of the decoder's kernels).

Two measurements, each run once on the code before the change and once after:

    python scripts/numerics_check.py val-loss OUT.json        # Dinomaly, 200 steps, seeds 0 1 2
    python scripts/numerics_check.py maps CKPT OUT.npz        # maps of a fixed checkpoint
    python scripts/numerics_check.py compare BEFORE AFTER     # the two files of one kind

``val-loss`` trains Dinomaly under the uniform protocol for 200 steps (16 images per step, bf16, the
feature cache) and validates: the validation loss is what configurations are chosen on. ``maps`` runs the
first 96 test images of PiCo-Sim through a checkpoint and keeps their anomaly maps and scores.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import lightning as L
import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import open_dict

from pico_lab.configs import compose_config
from pico_lab.models.loading import load_module
from pico_lab.tasks.common import build_module, build_trainer
from pico_lab.tasks.train import validation_summary


def val_loss(seed: int, steps: int = 200) -> float:
    with tempfile.TemporaryDirectory() as out:
        cfg = compose_config(
            [
                "+experiment=baselines",
                "model=dinomaly",
                f"seed={seed}",
                f"trainer.max_steps={steps}",
                f"paths.output_dir={out}",
                "logger=none",
            ]
        )
        with open_dict(cfg):
            del cfg["hydra"]  # a composed config has no Hydra run to resolve it against
        L.seed_everything(seed, workers=True)
        datamodule = instantiate(cfg.data, _convert_="all")
        module = build_module(cfg)
        trainer = build_trainer(cfg)
        trainer.fit(module, datamodule=datamodule)
        return validation_summary(trainer.validate(module, datamodule=datamodule, verbose=False), module)["loss"]


def maps(ckpt: str, n_images: int = 96) -> dict[str, np.ndarray]:
    module = load_module(ckpt).eval()
    with tempfile.TemporaryDirectory() as out:
        cfg = compose_config([f"paths.output_dir={out}", "data.batch_size=16"])
        datamodule = instantiate(cfg.data, _convert_="all")
    datamodule.setup("test")
    collected: dict[str, list] = {"anomaly_map": [], "pred_score": []}
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        for batch in datamodule.test_dataloader():
            outputs = module.model.predict(batch)
            for key in collected:
                collected[key].append(outputs[key].float().numpy())
            if sum(len(a) for a in collected["pred_score"]) >= n_images:
                break
    return {k: np.concatenate(v)[:n_images] for k, v in collected.items()}


def compare(before: Path, after: Path) -> dict:
    if before.suffix == ".json":
        b, a = json.loads(before.read_text()), json.loads(after.read_text())
        rel = {s: (a[s] - b[s]) / b[s] for s in b}
        return {"before": b, "after": a, "relative_change": rel, "max_abs_relative_change": max(map(abs, rel.values()))}
    b, a = np.load(before), np.load(after)
    m_b, m_a = b["anomaly_map"], a["anomaly_map"]
    rel_map = np.abs(m_a - m_b) / np.maximum(np.abs(m_b), 1e-6)
    rel_score = np.abs(a["pred_score"] - b["pred_score"]) / np.abs(b["pred_score"])
    return {
        "images": len(m_b),
        "maps_max_relative_abs_diff": float(rel_map.max()),
        "maps_mean_relative_abs_diff": float(rel_map.mean()),
        "maps_max_abs_diff_over_map_range": float(np.abs(m_a - m_b).max() / (m_b.max() - m_b.min())),
        "scores_max_relative_abs_diff": float(rel_score.max()),
    }


if __name__ == "__main__":
    kind, *args = sys.argv[1:]
    if kind == "val-loss":
        Path(args[0]).write_text(json.dumps({str(s): val_loss(s) for s in (0, 1, 2)}, indent=2))
    elif kind == "maps":
        np.savez_compressed(args[1], **maps(args[0]))
    elif kind == "compare":
        print(json.dumps(compare(Path(args[0]), Path(args[1])), indent=2))
    else:
        raise SystemExit(__doc__)
