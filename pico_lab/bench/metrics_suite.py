"""Suite ``metrics``: exact vs legacy AUPRO on synthetic 256x256 maps (their speed).

The maps are smooth noise plus a blurred bump of random strength on elliptical defect blobs that
cover about 1.5 % of all pixels (about 60 % of the maps have 1–3 blobs), the regime of M2AD.
Settings under ``bench.metrics`` (all optional): ``num_maps`` (2000), ``size`` (256),
``seed`` (0), ``legacy`` (true), ``dtypes`` ([float32, float16]), ``repeats`` (bench.repeats, at most 3;
exact timings report the best run; runs stop early once the fastest ``bench.min_repeats`` agree within
``bench.spread``).
"""

from __future__ import annotations

import time

import numpy as np
import torch
import torch.nn.functional as F
from omegaconf import DictConfig

from pico_lab.bench.timing import Repeats
from pico_lab.metrics.aupro import aupro, aupro_legacy
from pico_lab.registry import register


def synthetic_maps(num_maps: int, size: int = 256, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(maps float32 (N, S, S), masks bool (N, S, S)): smooth noise with brighter defect blobs."""
    gen = torch.Generator().manual_seed(seed)
    noise = F.interpolate(torch.rand(num_maps, 1, size // 8, size // 8, generator=gen), size=size, mode="bicubic")
    axis = torch.arange(size, dtype=torch.float32)
    yy, xx = torch.meshgrid(axis, axis, indexing="ij")
    masks = torch.zeros(num_maps, size, size, dtype=torch.bool)
    signal = torch.zeros(num_maps, size, size)
    defective = torch.rand(num_maps, generator=gen) < 0.6
    scale = size / 256
    for blob in range(3):
        active = defective & ((blob == 0) | (torch.rand(num_maps, generator=gen) < 0.5))
        cy, cx = (torch.rand(2, num_maps, 1, 1, generator=gen) * 0.7 + 0.15) * size
        ry, rx = (torch.rand(2, num_maps, 1, 1, generator=gen) * 16 + 8) * scale
        inside = ((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2 <= 1.0
        inside &= active[:, None, None]
        strength = torch.rand(num_maps, 1, 1, generator=gen) + 0.2
        masks |= inside
        signal = torch.maximum(signal, inside.float() * strength)
    smooth = F.avg_pool2d(signal[:, None], kernel_size=9, stride=1, padding=4, count_include_pad=False)[:, 0]
    maps = (noise[:, 0] + smooth).numpy().astype(np.float32)
    return maps, masks.numpy()


def _timed(fn, *args) -> tuple[float | None, float]:
    start = time.perf_counter()
    value = fn(*args)
    return value, time.perf_counter() - start


@register("bench", "metrics")
def metrics_suite(cfg: DictConfig) -> list[dict]:
    """Seconds and values of exact AUPRO (per map dtype) and the 200-threshold legacy AUPRO."""
    opts = cfg.bench.get("metrics") or {}
    num_maps, size = int(opts.get("num_maps", 2000)), int(opts.get("size", 256))
    maps, masks = synthetic_maps(num_maps, size, int(opts.get("seed", 0)))
    context = {"maps": f"{num_maps}x{size}x{size}", "defect_pixels_%": round(100 * float(masks.mean()), 2)}
    rows: list[dict] = []

    def row(name: str, value: float, unit: str) -> None:
        rows.append({"suite": "metrics", "name": name, "value": value, "unit": unit, **context})

    most = max(1, min(int(opts.get("repeats", cfg.bench.get("repeats", 3))), 3))
    base = Repeats.from_cfg(cfg)
    rule = Repeats(min(base.min_repeats, most), most, base.spread)
    exact32, exact32_time = None, None
    for dtype in list(opts.get("dtypes", ["float32", "float16"])):
        typed = maps.astype(dtype)
        runs: list[tuple[float, float]] = []
        while not rule.settled([s for _, s in runs]):
            runs.append(_timed(aupro, typed, masks))
        value, seconds = runs[0][0], min(s for _, s in runs)
        if dtype == "float32":
            exact32, exact32_time = value, seconds
        row(f"AUPRO exact ({dtype}) time, best of {len(runs)}", round(seconds, 3), "s")
        row(f"AUPRO exact ({dtype}) value", round(value, 6), "")
    if opts.get("legacy", True):
        legacy, seconds = _timed(aupro_legacy, maps, masks)
        row("AUPRO legacy (200 thresholds, float32) time", round(seconds, 3), "s")
        row("AUPRO legacy (200 thresholds, float32) value", round(legacy, 6), "")
        if exact32 is not None:
            row("AUPRO legacy - exact (float32)", round(legacy - exact32, 6), "")
            row("AUPRO legacy time / exact time (float32)", round(seconds / exact32_time, 1), "x")
    return rows
