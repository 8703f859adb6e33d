"""``policy=oracle``: the score oracle — the ceiling set by the detector's own scores (an UPPER BOUND).

Not a usable policy: it reads the case's label and the pre-scanned score of every candidate pose
(:mod:`pico_lab.active.prescan`: each pose reached by the loop's own move from the start and scored once with the
standardised score). For a defective object it moves to the highest-scoring reachable pose, for a normal one to
the lowest-scoring (staying at the start where that is the best), and decides at that view (decision rule
``oracle`` of :mod:`pico_lab.active.loop`). Its threshold is fixed like every policy's, on its own normal
calibration trajectories: there it always picks the lowest reachable view, so the threshold is the
``1 - false_positive_rate`` quantile of the lowest reachable score over the calibration normals — at most any
policy's threshold (every policy decides at a reachable view of the same cases), and on the defective cases it
decides at the highest reachable score, so its TPR is at least every policy's
(``tests/test_active_ceiling.py``).
"""

from __future__ import annotations

import math

from pico_lab.active.loop import ORACLE
from pico_lab.active.policy import Policy, PolicyError, nearest_move
from pico_lab.registry import register


@register("policy", "oracle")
class OraclePolicy(Policy):
    """One move to the best pre-scanned reachable pose (highest score: defective; lowest: normal), or none.

    ``uncertainty``: the U recorded with its views (``eq7`` | ``map``; the oracle does not read it);
    ``protocol``: only ``oracle``, its own decision rule (the view it chose)."""

    peeks = True
    upper_bound = True

    def __init__(self, uncertainty: str = "map", protocol: str = ORACLE) -> None:
        if protocol != ORACLE:
            raise ValueError(
                f"policy.protocol={protocol!r}: the score oracle decides at the view it chose (protocol {ORACLE!r}); "
                "a run recorded with another protocol used the former pixel-ranking oracle, which no longer exists"
            )
        super().__init__("evidence", uncertainty)
        self.protocol = ORACLE

    def select(self, history, options, peek=None):
        if peek is None:
            raise PolicyError("the oracle policy needs the loop's peek function (Policy.peeks = True)")
        if len(history) > 1:  # it has moved to its choice
            return None
        ordered = nearest_move(history[-1].pose, options)
        truths = [peek(pose) for pose in ordered]
        if any("prescan_score" not in t for t in truths):
            raise PolicyError("the oracle policy needs the case's pre-scan (LoopSettings.prescan)")
        sign = 1.0 if truths and truths[0]["label"] else -1.0  # defective: the highest score; normal: the lowest
        known = [(sign * t["prescan_score"], pose) for t, pose in zip(truths, ordered)
                 if math.isfinite(t["prescan_score"])]
        if not known:
            return None
        value, pose = max(known, key=lambda item: item[0])  # the first best: the nearest of equals
        return pose if value > sign * history[0].score else None
