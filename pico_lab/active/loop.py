"""The closed loop of Algorithm 1 (paper §3.6) and the evidence-seeking loop, each with its open points explicit.

At step t (t = 0 is the starting view) the model gives the observation's U_t (the policy's ``uncertainty``:
Eq. 7 or the scale-free map U) and s_t (top-1 % local error: defect evidence; standardised per class and
light when the settings carry a :class:`~pico_lab.active.score_reference.ScoreReference`). The policy's ``protocol``
fixes when the loop stops and how it decides; a decision with a budget of k moves compares a statistic of
the views visited within k moves with the policy's threshold for k (fixed on normal trajectories,
:mod:`pico_lab.active.calibration`):

- ``paper`` (Algorithm 1): stop once U_t < tau; the statistic is the score of the first view with U < tau,
  or, when none was found, of the lowest-U view visited (Algorithm 1 leaves that case open).
- ``evidence``: stop once a view scores above the threshold of the full budget (positive evidence) or the
  reachable surface has been seen under reliable light (``coverage_target`` of it,
  :class:`~pico_lab.active.coverage.CoverageTracker`); the statistic is the maximum score visited.

- ``oracle`` (the score oracle, an upper bound: ``plugins/policies/oracle.py``): no stop rule of its own; the
  statistic is the score of the last view visited within k moves (the view the oracle chose: with the case's
  pre-scan, :mod:`pico_lab.active.prescan`, the highest-scoring reachable view of a defective object and the
  lowest of a normal one).

All also stop when T moves are made, the policy stops, or no candidate is left. The trajectory does not
depend on T (the stop rules only truncate it), so one run with T = 3 gives the decisions for k = 0..3.
A move that fails (unreachable, not settled) is recorded, does not count against T, and makes the pose
unavailable for the rest of the case.
"""

from __future__ import annotations

import math
import time
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from pico_lab.active.cases import Case
from pico_lab.active.coverage import CoverageTracker
from pico_lab.active.env import ActiveEnv, EnvError
from pico_lab.active.policy import PROTOCOLS, Policy, PolicyContext, PolicyError, Seen
from pico_lab.active.prescan import CasePrescan, defect_type_of
from pico_lab.active.score_reference import ScoreReference

if TYPE_CHECKING:  # the scorer imports torch; the loop only calls it
    from pico_lab.active.scorer import ModelScorer, Scored


@dataclass(frozen=True)
class LoopSettings:
    """``thresholds[k]``: the decision threshold with a budget of k moves (+inf while calibrating: the
    evidence stop never fires, so a normal trajectory runs its full course); ``tau``: per uncertainty kind;
    ``reference``: standardises every score by the case's class and light (None: the model's raw score);
    ``prescan``: case id -> :class:`~pico_lab.active.prescan.CasePrescan`, the pre-scanned score of every
    candidate pose (handed to a ``peeks`` policy only: the score oracle's privilege)."""

    tau: dict[str, float]
    thresholds: tuple[float, ...]
    max_moves: int = 3
    max_failed_moves: int = 3
    coverage_target: float = 0.9
    reference: ScoreReference | None = None
    prescan: Mapping[str, CasePrescan] | None = None

    def __post_init__(self) -> None:
        if self.max_moves < 0:
            raise ValueError(f"active.max_moves must be >= 0, got {self.max_moves}")
        if len(self.thresholds) != self.max_moves + 1:
            raise ValueError(f"{len(self.thresholds)} thresholds for budgets 0..{self.max_moves}")
        if any(math.isnan(t) for t in self.thresholds):
            raise ValueError("a decision threshold is NaN: were the normal calibration trajectories scored?")
        if not 0.0 < self.coverage_target <= 1.0:
            raise ValueError(f"active.coverage_target must be in (0, 1], got {self.coverage_target}")


@dataclass
class StepRecord:
    pose: dict
    uncertainty: float  # the U the policy reads
    score: float
    uncertainties: dict = field(default_factory=dict)  # every U kind (eq7, map) of this view
    coverage: float = math.nan  # share of the reachable surface reliably seen after this view
    defect_pixels: int | None = None  # ground truth at this view (reports only; never shown to the policy)
    move: dict | None = None  # the MoveReport that brought the arm here (None at step 0)
    seconds: float = 0.0  # wall time of this step: move + observation + inference
    raw_score: float = math.nan  # the model's score before the score reference (= score without one)


class KeptView(NamedTuple):
    """A view a case kept for its strip (:func:`pico_lab.reports.active_figures.case_strip`): the camera image and
    the model's anomaly map of it."""

    image: np.ndarray
    anomaly_map: np.ndarray


@dataclass
class CaseResult:
    case_id: str
    env: str
    policy: str
    category: str
    label: int
    reason: str
    kind: str = ""  # hard-case kind (hidden | washed_out | nuisance | calibration)
    protocol: str = "evidence"
    object: str = ""
    rig: str = ""
    uncertainty_kind: str = "map"  # which U the policy read (eq7 | map)
    steps: list[StepRecord] = field(default_factory=list)
    stop: str = ""  # tau | evidence | covered | budget | policy | no_candidates | move_failures | failure
    failed_moves: list[dict] = field(default_factory=list)
    failure: str | None = None
    statistics: list[float] = field(default_factory=list)  # the decision statistic with a budget of k moves
    decisions: list[int] = field(default_factory=list)  # decision with a budget of k moves
    decided_at: list[int] = field(default_factory=list)  # index of the view whose score decides
    peeks: int = 0
    seconds: float = 0.0
    images: list[KeptView] = field(default_factory=list, repr=False)  # every view, when kept
    defect_type: str = "unknown"  # the case's defect type (records written before it existed: unknown)

    @property
    def moves(self) -> int:
        return max(len(self.steps) - 1, 0)

    def correct(self) -> list[int]:
        return [int(d == self.label) for d in self.decisions]

    def uncertainty_at(self, k: int) -> float:
        """U of the view the decision is made at with a budget of k moves (Fig. 6a's "collapse")."""
        if not self.steps or not self.decided_at:
            return math.nan
        return self.steps[self.decided_at[k]].uncertainty

    def to_dict(self) -> dict:
        out = asdict(self)
        out.pop("images")
        out["moves"] = self.moves
        out["correct"] = self.correct()
        return out


ORACLE = "oracle"  # the score oracle's decision rule: the last view it visited (the one it chose)
DECISION_RULES = (*PROTOCOLS, ORACLE)


def decision_view(uncertainty: Sequence[float], scores: Sequence[float], budget: int, tau: float, protocol: str) -> int:
    """Index of the view whose score is the decision statistic with a budget of ``budget`` moves."""
    if protocol not in DECISION_RULES:
        raise ValueError(f"protocol must be one of {DECISION_RULES}, got {protocol!r}")
    n = min(budget + 1, len(scores))
    if n == 0:
        raise ValueError("a decision needs at least one observed view")
    if protocol == ORACLE:
        return n - 1
    if protocol == "evidence":
        return int(np.argmax(scores[:n]))
    for j in range(n):
        if uncertainty[j] < tau:
            return j
    return int(np.argmin(uncertainty[:n]))


def decide(
    uncertainty: Sequence[float], scores: Sequence[float], budget: int, tau: float, threshold: float, protocol: str
) -> tuple[int, int]:
    """(decision, index of the deciding view) using the views visited within ``budget`` moves."""
    j = decision_view(uncertainty, scores, budget, tau, protocol)
    return int(scores[j] > threshold), j


def case_rng(seed: int, case_id: str) -> np.random.Generator:
    """A policy's generator for one case: depends on the run seed and the case only."""
    return np.random.default_rng([seed, zlib.crc32(case_id.encode())])


def run_case(
    env: ActiveEnv,
    policy: Policy,
    policy_name: str,
    scorer: ModelScorer,
    case: Case,
    settings: LoopSettings,
    seed: int = 0,
    keep_images: bool = False,
) -> CaseResult:
    """One episode under the policy's protocol; environment and policy failures are recorded, not raised."""
    protocol, kind = policy.protocol, policy.uncertainty
    result = CaseResult(
        case.case_id, case.env, policy_name, case.category, case.label, case.reason, case.kind, protocol,
        case.object, case.rig, kind, defect_type=defect_type_of(case),
    )
    tau = float(settings.tau.get(kind, math.nan))
    if protocol == "paper" and math.isnan(tau):
        raise ValueError(f"policy {policy_name!r}: no tau for uncertainty {kind!r} (calibrate first)")
    evidence_threshold = settings.thresholds[-1]
    start = time.perf_counter()
    coverage: CoverageTracker | None = None

    def observe(observation, move: dict | None, began: float) -> Seen:
        scored: Scored = scorer(observation.image, case.category, observation.foreground)
        score = scored.score
        if settings.reference is not None:
            score = settings.reference.standardise(score, case.category, case.rig)
        if coverage is not None:
            coverage.update(observation.pose, observation.image, observation.foreground)
        pixels = int(observation.mask.sum()) if observation.mask is not None else None
        result.steps.append(
            StepRecord(
                observation.pose.to_dict(),
                scored.uncertainties[kind],
                score,
                dict(scored.uncertainties),
                coverage.fraction() if coverage is not None else math.nan,
                pixels,
                move,
                time.perf_counter() - began,
                scored.score,
            )
        )
        if keep_images:
            result.images.append(KeptView(observation.image, scored.anomaly_map))
        return Seen(observation.pose, scored.uncertainties[kind], score)

    try:
        began = time.perf_counter()
        observation = env.reset(case)
        candidates = tuple(env.candidates())
        coverage = CoverageTracker(env.coverage_model(), candidates)
        seen = [observe(observation, None, began)]
        context = PolicyContext(case.category, case.rig, case.initial_pose, candidates, coverage)
        policy.reset(context, case_rng(seed, case.case_id))
        visited, unreachable = {observation.pose}, set()
        peeked: set = set()

        scan = (settings.prescan or {}).get(case.case_id)

        def peek(pose) -> dict:
            """The ground truth of a candidate pose: the case's label, the pose's pre-scanned score (``prescan_score``,
            NaN where not reached; absent without a pre-scan) and its ground-truth statistics (the oracle's
            privilege; counted)."""
            peeked.add(pose)
            truth = {**((case.truth.get("poses") or {}).get(pose.key) or {}), "label": int(case.label)}
            if scan is not None:
                truth["prescan_score"] = scan.score_at(pose)
            return truth

        while True:
            if protocol == "paper" and seen[-1].uncertainty < tau:
                result.stop = "tau"
                break
            if protocol == "evidence" and seen[-1].score > evidence_threshold:
                result.stop = "evidence"
                break
            if protocol == "evidence" and coverage.fraction() >= settings.coverage_target:
                result.stop = "covered"
                break
            if len(seen) - 1 >= settings.max_moves:
                result.stop = "budget"
                break
            options = [p for p in candidates if p not in visited and p not in unreachable]
            if not options:
                result.stop = "no_candidates"
                break
            began = time.perf_counter()
            pose = policy.select(tuple(seen), tuple(options), peek if policy.peeks else None)
            if pose is None:
                result.stop = "policy"
                break
            if pose not in options:
                shown = pose.label() if hasattr(pose, "label") else repr(pose)
                raise PolicyError(
                    f"policy {policy_name!r} returned pose {shown} "
                    f"which is not among the {len(options)} candidate poses "
                    f"({', '.join(p.label() for p in options)})"
                )
            report, observation = env.move(pose)
            if not report.ok:
                result.failed_moves.append(report.to_dict())
                unreachable.add(pose)
                if len(result.failed_moves) >= settings.max_failed_moves:
                    result.stop = "move_failures"
                    break
                continue
            visited.add(pose)
            seen.append(observe(observation, report.to_dict(), began))
        result.peeks = len(peeked)
    except (EnvError, PolicyError) as err:
        result.failure, result.stop = f"{type(err).__name__}: {err}", "failure"
    if result.failure is None:
        u = [s.uncertainty for s in result.steps]
        s = [s.score for s in result.steps]
        for k in range(settings.max_moves + 1):
            j = decision_view(u, s, k, tau, protocol)
            result.decided_at.append(j)
            result.statistics.append(float(s[j]))
            result.decisions.append(int(s[j] > settings.thresholds[k]))
    result.seconds = time.perf_counter() - start
    return result
