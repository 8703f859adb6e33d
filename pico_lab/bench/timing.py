"""Adaptive repeats: time a measurement until its best rounds agree, so a quiet machine needs few rounds.

Rule (:class:`Repeats`): at least ``min_repeats`` rounds; stop as soon as the ``min_repeats`` fastest rounds so far
agree within ``spread`` (slowest / fastest - 1 <= spread), and after ``max_repeats`` rounds at the latest.
The reported figure is the best round (other processes on a shared machine only ever slow a round down,
as ``timeit`` takes its minimum): the rule stops once ``min_repeats - 1`` other rounds confirm it, however many
rounds a busy neighbour slowed in between (asking the *last* rounds to agree let one slow round among them
restart the wait). The spread of the compared rounds goes beside it, so a row that stopped at ``max_repeats``
without agreeing shows a spread above ``spread``.
Settings: ``bench.min_repeats``, ``bench.repeats`` (the most rounds) and ``bench.spread`` in config.yaml.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from omegaconf import DictConfig, OmegaConf

from pico_lab.errors import ConfigError


@dataclass(frozen=True)
class Repeats:
    """How many timed rounds one measurement takes (see the module docstring)."""

    min_repeats: int = 2
    max_repeats: int = 5
    spread: float = 0.05

    def __post_init__(self) -> None:
        if not 1 <= self.min_repeats <= self.max_repeats:
            raise ConfigError(
                f"bench.min_repeats={self.min_repeats}, bench.repeats={self.max_repeats}: "
                "expected 1 <= min_repeats <= repeats"
            )
        if self.spread < 0:
            raise ConfigError(f"bench.spread={self.spread}: expected a fraction >= 0 (0.05 = 5 %)")

    @classmethod
    def from_cfg(cls, cfg: DictConfig, at_least: int = 1) -> Repeats:
        """The rule of ``cfg.bench`` (``bench.repeats`` below ``bench.min_repeats`` caps both: ``repeats=1`` is one
        round); ``at_least`` raises both bounds for a measurement that needs more rounds."""
        high = max(at_least, int(OmegaConf.select(cfg, "bench.repeats", default=5)))
        low = min(high, max(at_least, int(OmegaConf.select(cfg, "bench.min_repeats", default=2))))
        return cls(low, high, float(OmegaConf.select(cfg, "bench.spread", default=0.05)))

    def settled(self, seconds: list[float]) -> bool:
        """Whether ``seconds`` (the rounds so far) may stop: enough rounds and the fastest ones agree."""
        if len(seconds) >= self.max_repeats:
            return True
        return len(seconds) >= self.min_repeats and spread(self.compared(seconds)) <= self.spread

    def compared(self, seconds: list[float]) -> list[float]:
        """The rounds the stopping rule compares (the ``min_repeats`` fastest)."""
        return sorted(seconds)[: self.min_repeats]


def spread(seconds: list[float]) -> float:
    """Slowest / fastest - 1 of ``seconds`` (0.05: the rounds agree within 5 %)."""
    return max(seconds) / min(seconds) - 1 if min(seconds) > 0 else float("inf")


def time_until_settled(fn: Callable[[], object], rule: Repeats) -> list[float]:
    """Seconds of each timed call of ``fn`` (no warm-up here: call ``fn`` once before) until ``rule`` settles."""
    seconds: list[float] = []
    while not seconds or not rule.settled(seconds):
        start = time.perf_counter()
        fn()
        seconds.append(time.perf_counter() - start)
    return seconds


def time_interleaved(
    fn: Callable[[], object], reference: Callable[[], object], rule: Repeats
) -> tuple[list[float], list[float]]:
    """Seconds of ``fn`` and of ``reference``, one call of each per round (``reference`` first), until ``rule``
    settles on ``fn``'s rounds: both see the same stretch of a shared machine, so a ratio of their best rounds is
    not skewed by a neighbour that was busy while only one of them ran."""
    seconds: list[float] = []
    reference_seconds: list[float] = []
    while not seconds or not rule.settled(seconds):
        start = time.perf_counter()
        reference()
        middle = time.perf_counter()
        fn()
        seconds.append(time.perf_counter() - middle)
        reference_seconds.append(middle - start)
    return seconds, reference_seconds


def timing_columns(seconds: list[float], rule: Repeats) -> dict:
    """The context columns of a row timed by ``rule``: rounds taken and the spread of the compared ones (%)."""
    return {"rounds": len(seconds), "spread_%": round(100 * spread(rule.compared(seconds)), 1)}
