"""Suite ``data``: PiCo-Sim rendering + PNG writing speed, and reading (decode + resize) speed.

Rendering: a temporary PiCo-Sim set with the small preset's cell, views and illuminations
(shadows on) but few objects; ``render`` is images per second once the category's cell is built,
``render incl. setup`` adds compiling the cell and the renderer; the same set is also rendered with
two processes (one llvmpipe thread each; the bytes must match). Reading: the reader's DataLoader
over those images (decode + resize to 224 px, masks at 256), with 0 and 2 workers.
Knobs (``+bench.data.KEY=VALUE``): ``categories``, ``good_objects``, ``ng_objects``, ``read_epochs``.
The machine's load average is reported with each row: other processes slow rendering down.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from omegaconf import DictConfig

from pico_lab.bench import rate
from pico_lab.registry import register


def _load() -> float:
    return round(os.getloadavg()[0], 2)


@register("bench", "data")
def data_suite(cfg: DictConfig) -> list[dict]:
    from torch.utils.data import DataLoader

    from pico_lab.data.m2ad import scan_m2ad
    from pico_lab.data.records import ImageDataset
    from pico_lab.sim.dataset import SimDatasetConfig, generate

    knobs = dict(cfg.bench.get("data") or {})
    sim = SimDatasetConfig.from_dict(
        {
            "name": "bench",
            "categories": list(knobs.get("categories", ["Car", "Cube"])),
            "good_objects": int(knobs.get("good_objects", 3)),
            "ng_objects": int(knobs.get("ng_objects", 3)),
        }
    )
    per_object = len(sim.views) * len(sim.illuminations)
    rows: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        stamps: list[tuple[str, float]] = []
        start = time.perf_counter()
        manifest = generate(sim, Path(tmp), on_object=lambda r: stamps.append((r["category"], time.perf_counter())))
        total = time.perf_counter() - start
        steady_images, steady_seconds = 0, 0.0
        for category in sim.categories:
            times = [t for c, t in stamps if c == category]
            steady_images += (len(times) - 1) * per_object  # from the first finished object to the last
            steady_seconds += times[-1] - times[0]
        common = {
            "suite": "data",
            "image_size": sim.image_size,
            "shadow_size": sim.shadow_size,
            "illuminations": "+".join(sim.illuminations),
            "load_avg_1min": _load(),
        }
        rows.append(
            {
                **common,
                "name": "render + PNG write (steady)",
                "value": rate(steady_images / steady_seconds),
                "unit": "images/s",
                "images": steady_images,
            }
        )
        rows.append(
            {
                **common,
                "name": "render + PNG write incl. setup",
                "value": rate(manifest["num_images"] / total),
                "unit": "images/s",
                "images": manifest["num_images"],
            }
        )
        with tempfile.TemporaryDirectory() as tmp2:
            start = time.perf_counter()
            parallel = generate(sim, Path(tmp2), processes=2)
            seconds = time.perf_counter() - start
        assert parallel["files"] == manifest["files"], "parallel rendering changed the bytes"
        rows.append(
            {
                **common,
                "name": "render + PNG write incl. setup, 2 processes",
                "value": rate(parallel["num_images"] / seconds),
                "unit": "images/s",
                "images": parallel["num_images"],
                "load_avg_1min": _load(),
            }
        )
        train, test = scan_m2ad(tmp)
        records = train + test
        dataset = ImageDataset(records, image_size=224, mask_size=256)
        epochs = int(knobs.get("read_epochs", 2))
        for workers in (0, 2):
            loader = DataLoader(
                dataset, batch_size=16, shuffle=True, num_workers=workers, persistent_workers=workers > 0
            )
            next(iter(loader))  # start workers outside the timing
            start = time.perf_counter()
            count = 0
            for _ in range(epochs):
                for batch in loader:
                    count += len(batch["image"])
            seconds = time.perf_counter() - start
            rows.append(
                {
                    "suite": "data",
                    "name": f"read: decode + resize 256->224, {workers} workers",
                    "value": rate(count / seconds),
                    "unit": "images/s",
                    "images": count,
                    "load_avg_1min": _load(),
                }
            )
    return rows
