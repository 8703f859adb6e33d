"""Suite ``config``: how long composing the primary config takes (Hydra overhead per job)."""

from __future__ import annotations

from omegaconf import DictConfig

from pico_lab.bench.timing import Repeats, time_until_settled, timing_columns
from pico_lab.registry import register


@register("bench", "config")
def config_composition(cfg: DictConfig) -> list[dict]:
    from pico_lab.configs import compose_config

    rule = Repeats.from_cfg(cfg)
    compose_config(["+experiment=smoke"])  # warm-up: imports, the config search path
    seconds = time_until_settled(lambda: compose_config(["+experiment=smoke"]), rule)
    return [
        {
            "suite": "config",
            "name": "compose +experiment=smoke, best round",
            "value": round(min(seconds) * 1000, 2),
            "unit": "ms",
            **timing_columns(seconds, rule),
        }
    ]
