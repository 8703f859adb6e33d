"""The pre-scan: every candidate pose of a case, reached by the loop's own move from the starting pose and
scored once — the images a policy would see there, so the scores bound what any policy can find.

For each case the environment is reset to the case (the starting view, as the loop starts) and, for every other
candidate pose, reset again and moved there with :meth:`~pico_lab.active.env.ActiveEnv.move` — the same move the
loop makes from the start (the sim arm starts every move from the case's settled starting state, so a view does not
depend on the path to it: ``plugins/envs/sim_arm.py``) — then the view is scored with the loop's detector and
standardised by the run's :class:`~pico_lab.active.score_reference.ScoreReference` (per class and light), one image
at a time as the loop scores it. A move that fails is recorded (the pose is not reachable from the start). The
highest reachable score of a defective case and the lowest of a normal one are the ceiling of
:mod:`pico_lab.active.ceiling` and the score oracle's choices (``plugins/policies/oracle.py``).

Cost: one reset and one score per candidate pose per case (the start's reset serves the first move), i.e.
``len(candidates)`` scored images per case; :func:`prescan_cost` sums it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING

from pico_lab.active.cases import Case
from pico_lab.active.env import ActiveEnv, EnvError, MoveReport, Observation
from pico_lab.active.poses import Pose
from pico_lab.active.score_reference import ScoreReference

if TYPE_CHECKING:  # the scorer imports torch; reading pre-scan records does not need it
    from pico_lab.active.scorer import ModelScorer

UNKNOWN_DEFECT_TYPE = "unknown"


def defect_type_of(case) -> str:
    """The case's ``defect_type`` (cases and case records written before it existed: ``unknown``)."""
    return str(getattr(case, "defect_type", "") or UNKNOWN_DEFECT_TYPE)


@dataclass
class PoseScore:
    """One pre-scanned pose: its standardised score ``score`` and the detector's raw one (NaN: not reached)."""

    pose: dict  # Pose.to_dict()
    score: float = math.nan
    raw_score: float = math.nan
    reached: bool = True
    reason: str = ""  # why the move from the start failed


@dataclass
class CasePrescan:
    """Every candidate pose of one case, scored once. ``start``: the starting view; ``poses``: the other
    candidates, each reached by a move from the start. ``failure``: the case could not be presented."""

    case_id: str
    env: str
    label: int
    category: str = ""
    rig: str = ""
    kind: str = ""
    defect_type: str = UNKNOWN_DEFECT_TYPE
    start: PoseScore | None = None
    poses: list[PoseScore] = field(default_factory=list)
    failure: str | None = None
    seconds: float = 0.0
    images: int = 0  # images scored

    def reachable(self, budget: int) -> list[PoseScore]:
        """The views reachable within ``budget`` moves: the start alone at 0, every reached pose from 1 on."""
        if self.start is None:
            return []
        views = [self.start] if budget == 0 else [self.start, *self.poses]
        return [v for v in views if v.reached and math.isfinite(v.score)]

    def highest(self, budget: int) -> float:
        """The highest standardised score reachable within ``budget`` moves (NaN: none scored)."""
        scores = [v.score for v in self.reachable(budget)]
        return max(scores) if scores else math.nan

    def lowest(self, budget: int) -> float:
        """The lowest standardised score reachable within ``budget`` moves (NaN: none scored)."""
        scores = [v.score for v in self.reachable(budget)]
        return min(scores) if scores else math.nan

    def score_at(self, pose: Pose) -> float:
        """The pre-scanned score of ``pose`` (NaN: not a reached candidate)."""
        for view in self.reachable(1):
            if Pose.from_dict(view.pose) == pose:
                return view.score
        return math.nan

    def to_dict(self) -> dict:
        out = asdict(self)
        return json_safe(out)

    @classmethod
    def from_dict(cls, values: dict) -> CasePrescan:
        values = dict(values)
        start = values.pop("start", None)
        poses = values.pop("poses", [])
        return cls(
            **values,
            start=_pose_score(start) if start is not None else None,
            poses=[_pose_score(p) for p in poses],
        )


def _pose_score(values: dict) -> PoseScore:
    values = dict(values)
    for key in ("score", "raw_score"):
        values[key] = math.nan if values.get(key) is None else float(values[key])
    return PoseScore(**values)


def json_safe(node):
    """NaN and infinities as None, in nested dicts and lists: JSON has neither (a pre-scan's missing score is read
    back as NaN by :meth:`CasePrescan.from_dict`)."""
    if isinstance(node, float) and not math.isfinite(node):
        return None
    if isinstance(node, dict):
        return {k: json_safe(v) for k, v in node.items()}
    if isinstance(node, list):
        return [json_safe(v) for v in node]
    return node


def reach_from_start(env: ActiveEnv, case: Case, pose: Pose) -> tuple[MoveReport | None, Observation | None]:
    """The view of ``pose`` as the loop's first move gets it: reset to the case, then move from the start
    (``pose`` the starting pose: the starting view, no move). ``(report, None)`` when the move failed."""
    observation = env.reset(case)
    if pose == case.initial_pose:
        return None, observation
    return env.move(pose)


def prescan_case(
    env: ActiveEnv, scorer: ModelScorer, case: Case, reference: ScoreReference | None = None
) -> CasePrescan:
    """Every candidate pose of ``case`` reached from its start and scored once (environment errors recorded)."""
    began = time.perf_counter()
    out = CasePrescan(case.case_id, case.env, int(case.label), case.category, case.rig, case.kind,
                      defect_type_of(case))

    def scored(observation: Observation) -> PoseScore:
        raw = scorer(observation.image, case.category, observation.foreground).score
        out.images += 1
        score = reference.standardise(raw, case.category, case.rig) if reference is not None else raw
        return PoseScore(observation.pose.to_dict(), float(score), float(raw))

    try:
        out.start = scored(env.reset(case))
        at_start = True  # the start's reset serves the first move
        for pose in env.candidates():
            if pose == case.initial_pose:
                continue
            if not at_start:
                env.reset(case)
            report, observation = env.move(pose)
            at_start = False
            if observation is None:
                out.poses.append(PoseScore(pose.to_dict(), reached=False, reason=report.reason))
            else:
                out.poses.append(scored(observation))
    except EnvError as err:
        out.failure = f"{type(err).__name__}: {err}"
    out.seconds = time.perf_counter() - began
    return out


def prescan_cases(
    env: ActiveEnv,
    scorer: ModelScorer,
    cases: Sequence[Case],
    reference: ScoreReference | None = None,
    records_file=None,
) -> dict[str, CasePrescan]:
    """:func:`prescan_case` of every case (case id -> pre-scan); each appended to ``records_file`` when given."""
    import json

    out: dict[str, CasePrescan] = {}
    start = time.perf_counter()
    for k, case in enumerate(cases):
        scan = prescan_case(env, scorer, case, reference)
        out[case.case_id] = scan
        if records_file is not None:
            with open(records_file, "a") as handle:
                handle.write(json.dumps(scan.to_dict()) + "\n")
        if (k + 1) % 25 == 0 or k + 1 == len(cases):
            rate = (time.perf_counter() - start) / (k + 1)
            print(f"  {env.name}/prescan: {k + 1}/{len(cases)} cases ({rate:.2f} s/case)", flush=True)
    return out


@dataclass(frozen=True)
class PrescanCost:
    """What the pre-scan of one environment cost."""

    cases: int
    images: int
    failures: int
    seconds: float
    seconds_per_case: float
    seconds_per_image: float

    def to_dict(self) -> dict:
        return json_safe(asdict(self))


def prescan_cost(scans: Iterable[CasePrescan]) -> PrescanCost:
    """Cases, scored images, failures and wall seconds of a set of pre-scans."""
    scans = list(scans)
    images = sum(s.images for s in scans)
    seconds = sum(s.seconds for s in scans)
    return PrescanCost(
        len(scans),
        images,
        sum(s.failure is not None for s in scans),
        round(seconds, 3),
        seconds / len(scans) if scans else math.nan,
        seconds / images if images else math.nan,
    )
