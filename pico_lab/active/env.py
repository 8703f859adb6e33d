"""The environment interface of the active loop: reset to a case, observe, candidate poses, move.

Every environment keeps an observation log (what was captured, at which pose, and whether it was
the loop's own observation or an oracle ``peek``), so tests can check that a policy never receives
an observation of a pose it did not move to.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass, field
from typing import NamedTuple

import numpy as np

from pico_lab.active.cases import Case
from pico_lab.active.coverage import AngularCoverage, CoverageModel
from pico_lab.active.poses import Pose


class EnvError(RuntimeError):
    """A case the environment cannot present (unknown object, ungraspable, unreachable start)."""


class TooFewCases(EnvError):
    """``generate_cases`` could not find the requested hard cases; ``found`` (label -> cases, in the
    order found) holds those it did find, ``stats`` the generator statistics. The active task then
    runs the balanced part of them and records the shortfall (:func:`pico_lab.active.runner.prepare_cases`)."""

    def __init__(self, message: str, found: dict[int, list[Case]], wanted: dict[int, int], stats: dict) -> None:
        super().__init__(message)
        self.found, self.wanted, self.stats = found, wanted, stats


class Logged(NamedTuple):
    """One entry of an environment's observation log: ``action`` ``observe`` (the loop's own capture at the pose
    it moved to) or ``peek`` (an oracle's look at a pose it did not move to), and the pose."""

    action: str
    pose: Pose


@dataclass
class Observation:
    """One camera image at a pose. ``mask`` (ground truth) is for reports only, never for policies;
    ``foreground`` (the object's silhouette: what a robot gets by background subtraction) is public."""

    pose: Pose
    image: np.ndarray  # (H, W, 3) uint8 RGB, as the camera / the recorded file gives it
    rig: str
    mask: np.ndarray | None = None  # (H, W) bool defect mask
    foreground: np.ndarray | None = None  # (H, W) bool object pixels; None: unknown (every pixel)


@dataclass
class MoveReport:
    """The outcome of one move. ``ok`` False: the arm did not get there (``reason`` says why)."""

    target: Pose
    ok: bool
    reason: str = ""
    settle_seconds: float = 0.0  # simulated time from the command until settled
    steps: int = 0  # physics steps
    orientation_error_deg: float = math.nan  # achieved vs target object orientation
    position_error_mm: float = math.nan
    ik_iterations: int = 0
    timings: dict[str, float] = field(default_factory=dict)  # wall seconds: ik, physics, render / load

    def to_dict(self) -> dict:
        out = asdict(self)
        out["target"] = self.target.to_dict()
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in out.items()}


@dataclass
class EnvContext:
    """What an environment learns from the run: the data config the model was trained on."""

    data: dict  # the checkpoint's (resolved) data config
    data_dir: str = "data"
    validation: list = field(default_factory=list)  # the validation split's records (normal, never test)


class ActiveEnv(ABC):
    """Base class of ``env`` plugins. Subclasses implement the ``_``-methods."""

    name = "env"

    def __init__(self) -> None:
        self.log: list[Logged] = []  # every capture since the last reset
        self.case: Case | None = None
        self.pose: Pose | None = None

    # -- set-up ----------------------------------------------------------------------------------
    @abstractmethod
    def setup(self, context: EnvContext) -> None:
        """Bind to the model's data (sim config, data set root); called once before use."""

    @abstractmethod
    def generate_cases(self, num_cases: int, seed: int) -> tuple[list[Case], dict]:
        """Hard cases from ground truth only (half defective, half normal) and generator statistics.

        Raises :class:`TooFewCases` (with the cases it found) when the source cannot make them all."""

    def settings(self) -> dict:
        """Everything that decides the generated cases (hashed into the case file)."""
        return {"env": self.name}

    # -- episode ---------------------------------------------------------------------------------
    def reset(self, case: Case) -> Observation:
        """Present the case's object at its starting pose and light; returns the first observation."""
        self.log = []
        self.case = case
        self._reset(case)
        self.pose = case.initial_pose
        return self.observe()

    def observe(self) -> Observation:
        self.log.append(Logged("observe", self.pose))
        return self._capture()

    def peek(self, pose: Pose) -> Observation:
        """The observation at ``pose`` without moving there (the oracle's privilege; logged)."""
        self._check_candidate(pose)
        self.log.append(Logged("peek", pose))
        return self._capture_at(pose)

    def move(self, pose: Pose) -> tuple[MoveReport, Observation | None]:
        """Go to ``pose``; on success observe there. A failed move leaves the pose unchanged."""
        self._check_candidate(pose)
        report = self._move(pose)
        if not report.ok:
            return report, None
        self.pose = pose
        start = time.perf_counter()
        observation = self.observe()
        report.timings["observe"] = time.perf_counter() - start
        return report, observation

    @abstractmethod
    def candidates(self) -> list[Pose]:
        """Poses the loop may move to for the current case."""

    def trained_pose(self, pose: Pose) -> bool:
        """Whether training images show ``pose`` (a capture view of the data set), as opposed to a view between
        them that no training image shows; reports split decisions by it. Default: every pose is a trained one."""
        return True

    def coverage_model(self) -> CoverageModel:
        """The surface model of the current case (default: azimuth bins, no geometry)."""
        return AngularCoverage()

    def calibration_cases(self, num_cases: int, seed: int, rigs: list[str] | None) -> tuple[list[Case], dict]:
        """Normal objects that are not test objects, each with a starting pose and a light (from ``rigs``;
        None: the env's case lights) — the trajectories the decision thresholds are fixed on."""
        raise EnvError(f"{self.name}: this environment makes no calibration cases")

    def close(self) -> None:  # noqa: B027 - optional hook: most environments hold nothing to free
        """Free renderers and other resources."""

    # -- subclass hooks --------------------------------------------------------------------------
    @abstractmethod
    def _reset(self, case: Case) -> None: ...

    @abstractmethod
    def _capture(self) -> Observation: ...

    @abstractmethod
    def _capture_at(self, pose: Pose) -> Observation: ...

    @abstractmethod
    def _move(self, pose: Pose) -> MoveReport: ...

    def _check_candidate(self, pose: Pose) -> None:
        if self.case is None:
            raise EnvError(f"{self.name}: reset the environment to a case before moving")
        if pose not in self.candidates():
            raise ValueError(
                f"{self.name}: pose {pose.label()} is not a candidate pose of case {self.case.case_id}; "
                f"candidates: {[p.label() for p in self.candidates()]}"
            )
