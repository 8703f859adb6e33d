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
