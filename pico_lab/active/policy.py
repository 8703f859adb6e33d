"""The policy interface of the active loop (the ``policy`` plugins live in ``plugins/policies``).

A policy sees only what the loop has observed: for each visited view its pose, U and anomaly score
(:class:`Seen`), plus the case's public context (category, light, starting pose) and the
calibration (tau, threshold, the validation prior of U). It never receives images of poses it has
not moved to; the one exception is a policy with ``peeks = True`` (the oracle upper bound), which
is handed a ``peek`` function and whose peeks are logged by the environment.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from pico_lab.active.calibration import Calibration
from pico_lab.active.poses import Pose, angle_difference


class PolicyError(RuntimeError):
    """A policy broke the contract (e.g. chose a pose that is not a candidate)."""


@dataclass(frozen=True)
class Seen:
    """What a policy may know about a visited view."""

    pose: Pose
    uncertainty: float
    score: float


@dataclass(frozen=True)
class PolicyContext:
    """Public facts about a case: what the robot knows before looking (never the label)."""

    category: str
    rig: str
    initial_pose: Pose
    candidates: tuple[Pose, ...]


class Policy:
    """Base class of ``policy`` plugins: ``select`` the next pose, or ``None`` to stop and decide."""

    peeks = False  # True only for the oracle: it may observe poses it has not moved to
    upper_bound = False  # rows of such policies are labelled as upper bounds in the report

    def __init__(self) -> None:
        self.calibration: Calibration | None = None
        self.context: PolicyContext | None = None
        self.rng = np.random.default_rng(0)

    def setup(self, calibration: Calibration) -> None:
        """Called once per run with the validation calibration."""
        self.calibration = calibration

    def reset(self, context: PolicyContext, rng: np.random.Generator) -> None:
        """Called at the start of each case."""
        self.context, self.rng = context, rng

    def select(
        self, history: Sequence[Seen], options: Sequence[Pose], peek: Callable[[Pose], Seen] | None = None
    ) -> Pose | None:  # pragma: no cover - abstract
        """The next pose among ``options`` (unvisited, not known to be unreachable) or ``None``."""
        raise NotImplementedError


def nearest_move(current: Pose, options: Sequence[Pose]) -> list[Pose]:
    """``options`` ordered by the size of the move from ``current`` (ties keep their order)."""
    return sorted(options, key=lambda p: angle_difference(p.angle_deg, current.angle_deg))
