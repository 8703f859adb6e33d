"""``policy=passive``: never moves — every method's static setting (decides at the starting view)."""

from __future__ import annotations

from pico_lab.active.policy import Policy
from pico_lab.registry import register


@register("policy", "passive")
class PassivePolicy(Policy):
    """Stops at once; the loop decides at the starting view."""

    def select(self, history, options, peek=None):
        return None
