"""``policy=oracle``: the view that best shows the truth — the ceiling set by the detector.

An UPPER BOUND, not a usable policy: it reads the ground truth of the candidate poses (``peek``: visible
defect area, glare and shadow fractions from the simulator or the recorded masks). For a defective object it
moves to the pose with the largest visible defect area that is neither washed out by glare nor lost in
shadow (then the next such pose); for a normal object to the cleanest pose (least glare + shadow on the
object). It decides like every other ``evidence`` policy: the maximum score over the visited views against
a threshold fixed on its own normal calibration trajectories.
"""

from __future__ import annotations

from pico_lab.active.policy import Policy, nearest_move
from pico_lab.registry import register


def truth_value(stats: dict, glare_fraction: float = 0.5, shadow_fraction: float = 0.5) -> float:
    """How well a pose shows the truth: visible unspoilt defect pixels (defective), minus the spoilt
    share of the object (normal)."""
    if "defect_pixels" in stats:
        spoilt = max(stats.get("defect_glare", 0.0), stats.get("defect_shadow", 0.0))
        clear = spoilt < min(glare_fraction, shadow_fraction)
        return float(stats["defect_pixels"]) * (1.0 if clear else 1e-3 * (1.0 - spoilt))
    return -float(stats.get("object_glare", 0.0) + stats.get("object_shadow", 0.0))


@register("policy", "oracle")
class OraclePolicy(Policy):
    """argmax_p truth_value(p) over the unvisited candidates; poses without ground truth are skipped."""

    peeks = True
    upper_bound = True

    def select(self, history, options, peek=None):
        if peek is None:
            raise RuntimeError("the oracle policy needs the loop's peek function (Policy.peeks = True)")
        ordered = nearest_move(history[-1].pose, options)
        known = [(truth_value(stats), pose) for pose in ordered if (stats := peek(pose))]
        if not known:
            return None
        return max(known, key=lambda item: item[0])[1]
