"""``task=predict ckpt=PATH input=FOLDER_OR_IMAGE``: anomaly maps, scores and overlays for new images.

Any size, grey or RGB(A), 8- or 16-bit; files that are not readable images are reported and
skipped. Writes ``predictions.csv`` (path, score, uncertainty, threshold, decision), and per image
``maps/<name>.png`` (the map, colour-coded) and ``overlays/<name>.png`` (over the input, at its size).
The decision uses the threshold saved in the checkpoint (fixed on the validation split).
"""

from __future__ import annotations

import csv
import logging
import math
from pathlib import Path

import cv2
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from rich.progress import track

from pico_lab.models.loading import CheckpointError, load_module
from pico_lab.registry import register
from pico_lab.tasks.common import ConfigError, output_dir

log = logging.getLogger(__name__)
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp"}


def list_images(source: Path) -> list[Path]:
    if source.is_file():
        return [source]
    if not source.is_dir():
        raise ConfigError(f"input={source}: no such file or folder")
    files = sorted(p for p in source.rglob("*") if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise ConfigError(f"input={source}: no image files ({', '.join(sorted(IMAGE_SUFFIXES))}) in this folder")
    return files


def read_rgb(path: Path) -> np.ndarray:
    """H x W x 3 float32 RGB in [0, 1]; raises ValueError naming the file when it is not an image."""
    data = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if data is None or data.size == 0:
        raise ValueError(f"{path}: not a readable image")
    scale = 65535.0 if data.dtype == np.uint16 else 255.0 if data.dtype == np.uint8 else 1.0
    data = data.astype(np.float32) / scale
    if data.ndim == 2:
        data = np.repeat(data[:, :, None], 3, axis=2)
    elif data.shape[2] == 4:
        data = cv2.cvtColor(data, cv2.COLOR_BGRA2RGB)
    elif data.shape[2] == 3:
        data = cv2.cvtColor(data, cv2.COLOR_BGR2RGB)
    else:
        raise ValueError(f"{path}: {data.shape[2]} channels; expected 1, 3 or 4")
    return np.clip(data, 0.0, 1.0)


def colourise(anomaly_map: np.ndarray, low: float, high: float) -> np.ndarray:
    scaled = np.clip((anomaly_map - low) / max(high - low, 1e-12), 0, 1)
    return cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_JET)  # BGR


def chosen_model(cfg: DictConfig) -> dict | None:
    """The model config when the user chose one on the command line (to check the checkpoint against)."""
    overrides = HydraConfig.get().overrides.task if HydraConfig.initialized() else []
    if any(o.split("=")[0].lstrip("+~") in ("model",) for o in overrides):
        return OmegaConf.to_container(cfg.model, resolve=True)
    return None


@register("task", "predict")
def predict(cfg: DictConfig) -> list[dict]:
    if not cfg.get("ckpt") or not cfg.get("input"):
        raise ConfigError("task=predict needs ckpt=PATH (from task=train) and input=FOLDER_OR_IMAGE")
    try:
        module = load_module(cfg.ckpt, expect_model=chosen_model(cfg))
    except CheckpointError as err:
        raise ConfigError(str(err)) from err
    config = module.hparams["config"]
    image_size = int(config["data"].get("image_size", 224))
    map_size = int(config["data"].get("mask_size", image_size))
    threshold = float(module.image_threshold)
    files = list_images(Path(cfg.input))
    out = output_dir(cfg)
    (out / "maps").mkdir(parents=True, exist_ok=True)
    (out / "overlays").mkdir(parents=True, exist_ok=True)
    rows, skipped = [], []
    for path in track(files, description="predict"):
        try:
            rgb = read_rgb(path)
        except ValueError as err:
            log.warning("skipped %s", err)
            skipped.append(str(err))
            continue
        image = torch.from_numpy(cv2.resize(rgb, (image_size, image_size), interpolation=cv2.INTER_AREA))
        batch = {"image": image.permute(2, 0, 1)[None].contiguous(), "mask": torch.zeros(1, 1, map_size, map_size)}
        if cfg.get("category"):
            batch["category"] = [str(cfg.category)]
        with torch.no_grad():
            result = module(batch)
        anomaly_map = result["anomaly_map"][0, 0].float().numpy()
        score, uncertainty = float(result["pred_score"][0]), float(result["uncertainty"][0])
        stem = (
            path.relative_to(cfg.input).with_suffix("").as_posix().replace("/", "__")
            if path != Path(cfg.input)
            else path.stem
        )
        colour = colourise(anomaly_map, float(anomaly_map.min()), max(threshold, float(anomaly_map.max())))
        cv2.imwrite(str(out / "maps" / f"{stem}.png"), colour)
        full = cv2.resize(colour, (rgb.shape[1], rgb.shape[0]), interpolation=cv2.INTER_LINEAR)
        base = cv2.cvtColor((rgb * 255).astype(np.uint8), cv2.COLOR_RGB2BGR)
        cv2.imwrite(str(out / "overlays" / f"{stem}.png"), cv2.addWeighted(base, 0.55, full, 0.45, 0))
        decision = "n/a" if math.isnan(threshold) else ("anomalous" if score > threshold else "normal")
        rows.append(
            {
                "path": str(path),
                "score": score,
                "uncertainty": uncertainty,
                "threshold": threshold,
                "decision": decision,
                "width": rgb.shape[1],
                "height": rgb.shape[0],
            }
        )
    with open(out / "predictions.csv", "w", newline="") as handle:
        writer = csv.DictWriter(
            handle, fieldnames=["path", "score", "uncertainty", "threshold", "decision", "width", "height"]
        )
        writer.writeheader()
        writer.writerows(rows)
    if skipped:
        (out / "skipped.txt").write_text("\n".join(skipped) + "\n")
    print(f"predicted {len(rows)} image(s), skipped {len(skipped)}; outputs in {out}")
    return rows
