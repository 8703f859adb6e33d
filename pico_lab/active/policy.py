"""The policy interface of the active loop (the ``policy`` plugins live in ``plugins/policies``).

A policy sees only what the loop has observed: for each visited view its pose, U and anomaly score
(:class:`Seen`, which holds no ground truth), plus the case's public context (category, light, starting
pose, candidates, and the coverage of the object's surface seen so far under reliable light) and the
calibration. It never receives images of poses it has not moved to; the one exception is a policy with
``peeks = True`` (the oracle upper bound), which is handed a ``peek`` function returning the ground truth
of a candidate pose (visible defect area, glare, shadow); its peeks are counted.

Every policy runs under one of two **protocols** (constructor key ``protocol``), the stop and decision
rules of the loop (:mod:`pico_lab.active.loop`): ``paper`` (Algorithm 1: stop once U < tau, decide at
that view) or ``evidence`` (stop on positive evidence or a covered surface, decide by the maximum score
over the visited views); and reads one **uncertainty** (``uncertainty``): ``eq7`` (the paper's squared
reconstruction error) or ``map`` (:func:`pico_lab.active.uncertainty.map_uncertainty`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from pico_lab.active.calibration import Calibration
from pico_lab.active.coverage import CoverageTracker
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
    """Public facts about a case: what the robot knows before looking (never the label). ``coverage``: the
    surface seen under reliable light so far (updated by the loop after every observation)."""

    category: str
    rig: str
    initial_pose: Pose
    candidates: tuple[Pose, ...]
    coverage: CoverageTracker | None = None


PROTOCOLS = ("paper", "evidence")
UNCERTAINTIES = ("eq7", "map")


class Policy:
    """Base class of ``policy`` plugins: ``select`` the next pose, or ``None`` to stop and decide.

    ``protocol``: ``paper`` | ``evidence`` (the loop's stop and decision rules); ``uncertainty``: ``eq7`` |
    ``map`` (which U the policy and the ``paper`` protocol read)."""

    peeks = False  # True only for the oracle: it may look up the ground truth of poses it has not moved to
    upper_bound = False  # rows of such policies are labelled as upper bounds in the report

    def __init__(self, protocol: str = "evidence", uncertainty: str = "map") -> None:
        if protocol not in PROTOCOLS:
            raise ValueError(f"policy.protocol={protocol!r}; expected one of {PROTOCOLS}")
        if uncertainty not in UNCERTAINTIES:
            raise ValueError(f"policy.uncertainty={uncertainty!r}; expected one of {UNCERTAINTIES}")
        self.protocol, self.uncertainty = protocol, uncertainty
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
        self, history: Sequence[Seen], options: Sequence[Pose], peek: Callable[[Pose], dict] | None = None
    ) -> Pose | None:  # pragma: no cover - abstract
        """The next pose among ``options`` (unvisited, not known to be unreachable) or ``None``."""
        raise NotImplementedError


def nearest_move(current: Pose, options: Sequence[Pose]) -> list[Pose]:
    """``options`` ordered by the size of the move from ``current`` (ties keep their order)."""
    return sorted(options, key=lambda p: angle_difference(p.angle_deg, current.angle_deg))
