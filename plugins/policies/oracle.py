"""``policy=oracle``: observes every candidate pose and moves to the true minimum of U.

An UPPER BOUND for the uncertainty-driven policy, not a usable policy: it renders (or loads) the
candidates it has not moved to (``peeks``, logged by the environment) and so knows U(p) exactly
instead of estimating E[U(p)]. It does not see labels or masks, so it bounds the U criterion, not
accuracy itself.
"""

from __future__ import annotations

from pico_lab.active.env import EnvError
from pico_lab.active.policy import Policy, nearest_move
from pico_lab.registry import register


@register("policy", "oracle")
class OraclePolicy(Policy):
    """argmin_p U(p) over the unvisited candidates, with U(p) observed by peeking."""

    peeks = True
    upper_bound = True

    def select(self, history, options, peek=None):
        if peek is None:
            raise RuntimeError("the oracle policy needs the loop's peek function (Policy.peeks = True)")
        ordered = nearest_move(history[-1].pose, options)
        reachable = []
        for pose in ordered:
            try:
                reachable.append((peek(pose).uncertainty, pose))
            except EnvError:  # an unreachable pose cannot be observed: skip it
                continue
        if not reachable:
            return None
        return min(reachable, key=lambda item: item[0])[1]
