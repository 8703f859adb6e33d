"""The closed loop of Algorithm 1 (paper §3.6) with its two open points made explicit.

At step t (t = 0 is the starting view) the model gives the observation's U_t (global reconstruction
error: familiarity / nuisance) and s_t (top-1 % local error: defect evidence). Algorithm 1 leaves
open how the two relate and what happens when the moves run out; PiCo-Lab defines:

1. **Stopping**: if U_t < tau the loop decides at this view: anomalous iff s_t > threshold. U never
   enters the decision itself, only the choice of the view it is made at.
2. **Budget exhausted** (T moves made, U still >= tau; also when the policy stops or no candidate is
   left): ``min_uncertainty`` (default) decides at the lowest-U view visited; ``max_score`` calls the
   object anomalous iff the highest score over the visited views exceeds the threshold. Both rules
   are evaluated for every case.

Accuracy "at step k" is the decision the same loop would have made with a budget of k moves: the
trajectory does not depend on T (only the stopping test does), so one run with T = 3 gives k = 0..3.
A move that fails (unreachable, not settled) is recorded, does not count against T, and makes the
pose unavailable for the rest of the case.
"""

from __future__ import annotations

import math
import time
import zlib
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from pico_lab.active.cases import Case
from pico_lab.active.env import ActiveEnv, EnvError
from pico_lab.active.policy import Policy, PolicyContext, PolicyError, Seen
from pico_lab.active.scorer import ModelScorer, Scored

RULES = ("min_uncertainty", "max_score")


@dataclass(frozen=True)
class LoopSettings:
    tau: float
    threshold: float
    max_moves: int = 3
    rule: str = "min_uncertainty"
    max_failed_moves: int = 3

    def __post_init__(self) -> None:
        if self.rule not in RULES:
            raise ValueError(f"active.decision_rule must be one of {RULES}, got {self.rule!r}")
        if self.max_moves < 0:
            raise ValueError(f"active.max_moves must be >= 0, got {self.max_moves}")
        if math.isnan(self.threshold):
            raise ValueError("the decision threshold is NaN: was it fixed on the validation split?")


@dataclass
class StepRecord:
    pose: dict
    uncertainty: float
    score: float
    defect_pixels: int | None = None  # ground truth at this view (reports only; never shown to the policy)
    move: dict | None = None  # the MoveReport that brought the arm here (None at step 0)
    seconds: float = 0.0  # wall time of this step: move + observation + inference


@dataclass
class CaseResult:
    case_id: str
    env: str
    policy: str
    category: str
    label: int
    reason: str
    steps: list[StepRecord] = field(default_factory=list)
    stop: str = ""  # tau | budget | policy | no_candidates | move_failures | failure
    failed_moves: list[dict] = field(default_factory=list)
    failure: str | None = None
    decisions: dict[str, list[int]] = field(default_factory=dict)  # rule -> decision with a budget of k moves
    decided_at: dict[str, list[int]] = field(default_factory=dict)  # rule -> index of the deciding view
    peeks: int = 0
    seconds: float = 0.0
    images: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list, repr=False)  # (view, map) if kept

    @property
    def moves(self) -> int:
        return max(len(self.steps) - 1, 0)

    def correct(self, rule: str) -> list[int]:
        return [int(d == self.label) for d in self.decisions.get(rule, [])]

    def uncertainty_at(self, k: int, rule: str) -> float:
        """U of the view the decision is made at with a budget of k moves (Fig. 6a's "collapse")."""
        if not self.steps or rule not in self.decided_at:
            return math.nan
        return self.steps[self.decided_at[rule][k]].uncertainty

    def to_dict(self) -> dict:
        out = asdict(self)
        out.pop("images")
        out["moves"] = self.moves
        out["correct"] = {rule: self.correct(rule) for rule in self.decisions}
        return out


def decide(
    uncertainty: Sequence[float], scores: Sequence[float], budget: int, tau: float, threshold: float, rule: str
) -> tuple[int, int]:
    """(decision, index of the deciding view) using the views visited within ``budget`` moves."""
    if rule not in RULES:
        raise ValueError(f"decision rule must be one of {RULES}, got {rule!r}")
    n = min(budget + 1, len(uncertainty))
    if n == 0:
        raise ValueError("decide needs at least one observed view")
    for j in range(n):
        if uncertainty[j] < tau:
            return int(scores[j] > threshold), j
    if rule == "min_uncertainty":
        j = int(np.argmin(uncertainty[:n]))
    else:
        j = int(np.argmax(scores[:n]))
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
    """One episode of Algorithm 1; environment and policy failures are recorded, not raised."""
    result = CaseResult(case.case_id, case.env, policy_name, case.category, case.label, case.reason)
    start = time.perf_counter()

    def record(observation, scored: Scored, move: dict | None, began: float) -> None:
        pixels = int(observation.mask.sum()) if observation.mask is not None else None
        result.steps.append(
            StepRecord(
                observation.pose.to_dict(), scored.uncertainty, scored.score, pixels, move, time.perf_counter() - began
            )
        )
        if keep_images:
            result.images.append((observation.image, scored.anomaly_map))

    try:
        began = time.perf_counter()
        observation = env.reset(case)
        record(observation, scorer(observation.image, case.category), None, began)
        candidates = tuple(env.candidates())
        context = PolicyContext(case.category, case.rig, case.initial_pose, candidates)
        policy.reset(context, case_rng(seed, case.case_id))
        seen = [Seen(observation.pose, result.steps[0].uncertainty, result.steps[0].score)]
        visited, unreachable = {observation.pose}, set()
        peek_cache: dict = {}

        def peek(pose):
            if pose not in peek_cache:
                scored = scorer(env.peek(pose).image, case.category)
                peek_cache[pose] = Seen(pose, scored.uncertainty, scored.score)
            return peek_cache[pose]

        while True:
            if seen[-1].uncertainty < settings.tau:
                result.stop = "tau"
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
            record(observation, scorer(observation.image, case.category), report.to_dict(), began)
            seen.append(Seen(pose, result.steps[-1].uncertainty, result.steps[-1].score))
        result.peeks = len(peek_cache)
    except (EnvError, PolicyError) as err:
        result.failure, result.stop = f"{type(err).__name__}: {err}", "failure"
    if result.failure is None:
        u = [s.uncertainty for s in result.steps]
        s = [s.score for s in result.steps]
        for rule in RULES:
            pairs = [decide(u, s, k, settings.tau, settings.threshold, rule) for k in range(settings.max_moves + 1)]
            result.decisions[rule] = [d for d, _ in pairs]
            result.decided_at[rule] = [j for _, j in pairs]
    result.seconds = time.perf_counter() - start
    return result
