"""Suite ``config``: how long composing the primary config takes (Hydra overhead per job)."""

from __future__ import annotations

import time

from omegaconf import DictConfig

from pico_lab.registry import register


@register("bench", "config")
def config_composition(cfg: DictConfig) -> list[dict]:
    from pico_lab.configs import compose_config

    repeats = int(cfg.bench.get("repeats", 5))
    start = time.perf_counter()
    for _ in range(repeats):
        compose_config(["+experiment=smoke"])
    seconds = (time.perf_counter() - start) / repeats
    return [{"suite": "config", "name": "compose +experiment=smoke", "value": round(seconds * 1000, 2), "unit": "ms"}]
