"""``policy=random``: a uniformly random unvisited candidate pose (seeded per case)."""

from __future__ import annotations

from pico_lab.active.policy import Policy
from pico_lab.registry import register


@register("policy", "random")
class RandomPolicy(Policy):
    """Moves to a random unvisited pose; the generator depends on the run seed and the case only."""

    def select(self, history, options, peek=None):
        return options[int(self.rng.integers(len(options)))]
