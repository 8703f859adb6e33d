"""``task=predict ckpt=PATH input=FOLDER_OR_IMAGE``: anomaly maps, scores and overlays for new images.

Any size, grey or RGB(A), 8- or 16-bit; every file that is not a readable image is listed with its reason
in ``skipped.txt``. Images run in batches of ``predict_batch_size``. Writes ``predictions.csv`` (path, score,
uncertainty, threshold, decision), and per image ``maps/<name>.png`` (the map, colour-coded) and
``overlays/<name>.png`` (over the input at its size, with a colour bar and a caption: score, threshold,
decision), ``<name>`` being the input's path under ``input`` with its suffix kept (``x.jpg`` -> ``x.jpg.png``),
so outputs never collide. All maps share one colour scale with the threshold at its middle. The decision
uses the threshold saved in the checkpoint (fixed on the validation split). The outputs go to
``outputs/predict/<time>/`` (``hydra.run.dir``: conf/hydra/default.yaml), named in the last log line.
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


def list_images(source: Path) -> tuple[list[Path], list[str]]:
    """(image files, skipped lines ``path: reason``) of a file or a folder (recursive, sorted)."""
    if source.is_file():
        return [source], []
    if not source.is_dir():
        raise ConfigError(f"input={source}: no such file or folder")
    files, skipped = [], []
    for path in sorted(p for p in source.rglob("*") if p.is_file()):
        if path.suffix.lower() in IMAGE_SUFFIXES:
            files.append(path)
        else:
            skipped.append(f"{path}: not an image file (suffix {path.suffix or 'none'!r})")
    if not files:
        raise ConfigError(f"input={source}: no image files ({', '.join(sorted(IMAGE_SUFFIXES))}) in this folder")
    return files, skipped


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


def colour_scale(threshold: float, maps: list[np.ndarray]) -> tuple[float, float]:
    """One (low, high) for every map: the threshold in the middle, wide enough for every map's values."""
    lo = min(float(np.min(m)) for m in maps)
    hi = max(float(np.max(m)) for m in maps)
    if math.isnan(threshold):
        return lo, max(hi, lo + 1e-12)
    half = max(threshold - lo, hi - threshold, 1e-12)
    return threshold - half, threshold + half


def colourise(anomaly_map: np.ndarray, low: float, high: float) -> np.ndarray:
    scaled = np.clip((anomaly_map - low) / max(high - low, 1e-12), 0, 1)
    return cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_JET)  # BGR


def annotated_overlay(rgb: np.ndarray, colour: np.ndarray, low: float, high: float, caption: str) -> np.ndarray:
    """The map over the image (top left, at the input's size), a labelled colour bar (low .. high, its ticks at
    the figures' one precision, :func:`~pico_lab.reports.figures.score_decimals`) on the right and the caption
    below (BGR uint8). The canvas grows to hold every text whole, however small the image."""
    from pico_lab.reports.figures import score_decimals

    font, tick_scale, caption_scale, pad = cv2.FONT_HERSHEY_SIMPLEX, 0.35, 0.4, 3
    h, w = rgb.shape[:2]
    full = cv2.resize(colour, (w, h), interpolation=cv2.INTER_LINEAR)
    base = cv2.cvtColor((rgb * 255).astype(np.uint8), cv2.COLOR_RGB2BGR)
    overlay = cv2.addWeighted(base, 0.55, full, 0.45, 0)
    decimals = score_decimals([low, high])
    ticks = [f"{v:.{decimals}f}" for v in (high, (low + high) / 2, low)]
    tick_size = [cv2.getTextSize(t, font, tick_scale, 1) for t in ticks]
    tick_w = max(size[0][0] for size in tick_size)
    tick_h = max(size[0][1] + size[1] for size in tick_size)
    (label_w, label_h), label_base = cv2.getTextSize("anomaly score", font, tick_scale, 1)
    label = np.full((label_h + label_base + 2 * pad, label_w + 2 * pad, 3), 255, np.uint8)
    cv2.putText(label, "anomaly score", (pad, pad + label_h), font, tick_scale, (0, 0, 0), 1, cv2.LINE_AA)
    label = np.rot90(label)  # read bottom to top, beside the ticks
    height = max(h, label.shape[0], 3 * (tick_h + 2 * pad))
    bar_w = max(6, w // 20)
    ramp = np.linspace(1.0, 0.0, height, dtype=np.float32)[:, None].repeat(bar_w, axis=1)
    bar = np.full((height, bar_w + tick_w + 2 * pad + label.shape[1], 3), 255, np.uint8)
    bar[:, :bar_w] = cv2.applyColorMap((ramp * 255).astype(np.uint8), cv2.COLORMAP_JET)
    top = tick_size[0][0][1] + pad
    for text, y in zip(ticks, (top, height // 2 + tick_size[1][0][1] // 2, height - tick_size[2][1] - pad)):
        cv2.putText(bar, text, (bar_w + pad, y), font, tick_scale, (0, 0, 0), 1, cv2.LINE_AA)
    bar[: label.shape[0], -label.shape[1]:] = label
    image = np.full((height, w, 3), 255, np.uint8)
    image[:h] = overlay
    panel = np.concatenate([image, bar], axis=1)
    (text_w, text_h), text_base = cv2.getTextSize(caption, font, caption_scale, 1)
    width = max(panel.shape[1], text_w + 2 * pad)
    strip = np.full((text_h + text_base + 2 * pad + 4, width, 3), 255, np.uint8)
    cv2.putText(strip, caption, (pad, pad + 2 + text_h), font, caption_scale, (0, 0, 0), 1, cv2.LINE_AA)
    canvas = np.full((height, width, 3), 255, np.uint8)
    canvas[:, : panel.shape[1]] = panel
    return np.concatenate([canvas, strip], axis=0)


def output_name(path: Path, source: Path) -> str:
    """The input's path under ``source`` with ``/`` -> ``__`` and its suffix kept, + ``.png``."""
    relative = path.relative_to(source).as_posix() if path != source else path.name
    return relative.replace("/", "__") + ".png"


def chosen_model(cfg: DictConfig) -> dict | None:
    """The model config when the user chose one on the command line (to check the checkpoint against)."""
    overrides = HydraConfig.get().overrides.task if HydraConfig.initialized() else []
    if any(o.split("=")[0].lstrip("+~") in ("model",) for o in overrides):
        return OmegaConf.to_container(cfg.model, resolve=True)
    return None


@register("task", "predict")
def predict(cfg: DictConfig) -> list[dict]:
    """Maps, overlays and ``predictions.csv`` of the images of ``input`` under the weights of ``ckpt``."""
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
    source = Path(cfg.input)
    files, skipped = list_images(source)
    out = output_dir(cfg)
    (out / "maps").mkdir(parents=True, exist_ok=True)
    (out / "overlays").mkdir(parents=True, exist_ok=True)
    images = []
    for path in files:
        try:
            images.append((path, read_rgb(path)))
        except ValueError as err:
            skipped.append(str(err))
    for line in skipped:
        log.warning("skipped %s", line)
    results, batch_size, batches = [], max(1, int(cfg.get("predict_batch_size") or 16)), 0
    for start in track(range(0, len(images), batch_size), description="predict"):
        chunk = images[start : start + batch_size]
        stacked = np.stack([cv2.resize(rgb, (image_size,) * 2, interpolation=cv2.INTER_AREA) for _, rgb in chunk])
        batch = {"image": torch.from_numpy(stacked).permute(0, 3, 1, 2).contiguous(),
                 "mask": torch.zeros(len(chunk), 1, map_size, map_size)}
        if cfg.get("category"):
            batch["category"] = [str(cfg.category)] * len(chunk)
        with torch.no_grad():
            result = module(batch)
        batches += 1
        for i, (path, rgb) in enumerate(chunk):
            results.append((path, rgb, result["anomaly_map"][i, 0].float().numpy(), float(result["pred_score"][i]),
                            float(result["uncertainty"][i])))
    low, high = colour_scale(threshold, [r[2] for r in results]) if results else (0.0, 1.0)
    rows = []
    for path, rgb, anomaly_map, score, uncertainty in results:
        name = output_name(path, source)
        decision = "n/a" if math.isnan(threshold) else ("anomalous" if score > threshold else "normal")
        relation = "" if math.isnan(threshold) else (" > " if score > threshold else " <= ")
        caption = f"score {score:.3f}{relation}threshold {threshold:.3f}: {decision}"
        colour = colourise(anomaly_map, low, high)
        cv2.imwrite(str(out / "maps" / name), colour)
        cv2.imwrite(str(out / "overlays" / name), annotated_overlay(rgb, colour, low, high, caption))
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
    log.info("predicted %d image(s) in %d batch(es), skipped %d; outputs in %s", len(rows), batches, len(skipped),
             out)
    return rows
