"""``policy=evidence_seeking``: next-best-view for the reliably seen surface (beyond the paper).

The loop (protocol ``evidence``) keeps gathering views until one scores above the decision threshold
(positive evidence) or the reachable surface has been seen under reliable light; this policy picks each
next pose by the largest expected gain in reliably seen surface — the surface elements the pose would show
(from the class's defect-free geometry at the object's known pose) that no visited view showed under
reliable light (:class:`~pico_lab.active.coverage.CoverageTracker`, built from observed images only). A
self-occluded defect lies on surface the start view did not show, and a washed-out one on surface it did
not show reliably, so both are where the gain is. Ties go to the smaller move; with nothing left to gain
the policy stops.
"""

from __future__ import annotations

from pico_lab.active.policy import Policy, nearest_move
from pico_lab.registry import register


@register("policy", "evidence_seeking")
class EvidenceSeekingPolicy(Policy):
    """argmax_p |visible(p) \\ reliably seen|; ``min_gain`` (elements) below which it stops."""

    def __init__(self, min_gain: int = 1, protocol: str = "evidence", uncertainty: str = "map") -> None:
        super().__init__(protocol, uncertainty)
        if min_gain < 1:
            raise ValueError(f"policy.min_gain must be >= 1, got {min_gain}")
        self.min_gain = int(min_gain)

    def select(self, history, options, peek=None):
        coverage = self.context.coverage if self.context is not None else None
        if coverage is None:
            raise RuntimeError("evidence_seeking needs the loop's coverage tracker (PolicyContext.coverage)")
        ordered = nearest_move(history[-1].pose, options)
        gains = [coverage.gain(p) for p in ordered]
        best = max(range(len(ordered)), key=lambda i: gains[i])  # first maximum: the nearest of the best
        return ordered[best] if gains[best] >= self.min_gain else None
