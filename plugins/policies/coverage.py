"""``policy=coverage``: next-best-view by viewpoint diversity (farthest-point sampling).

A classical NBV objective (maximise coverage of the viewing sphere; e.g. Daudelin & Campbell,
"An Adaptable, Probabilistic, Next-Best View Algorithm for Reconstruction of Unknown 3-D
Objects", RA-L 2017, cited by the paper as [daudelin2017nbv]) reduced to our pose set: the next
pose maximises its smallest angular distance to the poses already seen. It ignores the model.
"""

from __future__ import annotations

from pico_lab.active.policy import Policy, nearest_move
from pico_lab.active.poses import pose_distance
from pico_lab.registry import register


@register("policy", "coverage")
class CoveragePolicy(Policy):
    """argmax_p min_i d(p, p_i); ties go to the smaller move from the current pose."""

    def select(self, history, options, peek=None):
        ordered = nearest_move(history[-1].pose, options)
        return max(ordered, key=lambda p: min(pose_distance(p, seen.pose) for seen in history))
