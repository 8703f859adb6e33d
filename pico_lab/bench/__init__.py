"""Benchmark suites for ``python -m pico_lab task=bench``.

A suite is a function ``suite(cfg) -> list[dict]`` registered as kind ``bench``; each row is one
measurement (``name``, ``value``, ``unit`` and any context columns). Speed and memory figures are
reported from here, never asserted by timed unit tests.
"""

from __future__ import annotations

import math


def rate(value: float) -> float:
    """A throughput for a row: one decimal, or three significant digits below 10, so a slow row (an emulated
    bf16 kernel on a busy host: 0.04 img/s) is never shown as 0.0."""
    if not math.isfinite(value) or value <= 0:
        return value
    return round(value, max(1, 2 - math.floor(math.log10(value))))


def run_precision(cfg) -> str:
    """``fp32`` | ``bf16``: the precision this bench run resolved (``precision=auto``: bf16 only where native).

    Read from the composed ``trainer.precision`` (``32`` | ``bf16-mixed``); a config without one (a test's tiny
    config) gets what ``precision=auto`` picks on this host. Every suite times its models at this precision, and
    anomalib's models at the same one.
    """
    from omegaconf import OmegaConf

    from pico_lab.hardware import choose_precision

    trainer = OmegaConf.select(cfg, "trainer.precision", default=None)
    if trainer is None:
        return choose_precision("auto")[0]
    return "bf16" if str(trainer).startswith("bf16") else "fp32"


def autocast(precision: str):
    """The CPU autocast of a run at ``precision``: bf16 (as Lightning's ``bf16-mixed``) for ``bf16``, off for fp32."""
    import torch

    return torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16")
