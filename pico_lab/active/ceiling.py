"""What a policy could have done: findable defects, clearable normals, efficiency, and the pre-scan's violations.

From the pre-scan (:mod:`pico_lab.active.prescan`: every candidate pose of a case reached by the loop's own move
from the start and scored once with the standardised score s), for policy P with thresholds t_P[k] (fixed at
the calibration false-positive rate on its own normal calibration trajectories, :mod:`pico_lab.active.calibration`):

- a defective case is **findable** with k moves when s(start) > t_P[0] (k = 0), or when the highest score over
  its reachable poses (the start included) exceeds t_P[k] (k >= 1): no policy deciding at visited views could
  flag it otherwise;
- a normal case is **clearable** when its decision can stay at or below t_P[k]: s(start) <= t_P[k] under the
  ``evidence`` protocol (its statistic is a maximum over views that include the start), the lowest reachable
  score <= t_P[k] under ``paper`` and the score oracle's rule (they decide at one view);
- **efficiency** = found / findable (true positives among the findable cases) and cleared / clearable (true
  negatives among the clearable), beside accuracy, TPR, TNR and the false-positive rate on the test's nuisance
  normals next to the calibration rate;
- a **violation**: a visited view scoring above its case's pre-scan maximum (or below its minimum) by more than
  ``tolerance`` — the pre-scan is then no bound (on the sim arm a view reached through other poses can differ
  from the one reached from the start; replay's fixed images allow none). More than ``max_violation_rate`` of
  an environment's defective cases with one above the maximum invalidates the run.

Paired comparisons: exact McNemar test (McNemar, Psychometrika 1947) of each policy against ``compare_with``
(passive, random and coverage) after T moves, on the cases both completed
(:func:`pico_lab.metrics.closed_loop.compare`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field

from pico_lab.active.loop import CaseResult
from pico_lab.active.poses import Pose
from pico_lab.active.prescan import CasePrescan, json_safe
from pico_lab.metrics.closed_loop import compare


@dataclass(frozen=True)
class CeilingSettings:
    """``active.ceiling``: the float tolerance of a violation (standardised score units), the share of defective
    cases with a violation above which a run is invalid, and the policies every policy is tested against."""

    tolerance: float = 1e-4
    max_violation_rate: float = 0.02
    compare_with: tuple[str, ...] = ("passive", "random", "coverage")

    def __post_init__(self) -> None:
        if not (isinstance(self.tolerance, int | float) and self.tolerance >= 0):
            raise ValueError(f"active.ceiling.tolerance must be a number >= 0, got {self.tolerance!r}")
        if not (isinstance(self.max_violation_rate, int | float) and 0.0 <= self.max_violation_rate <= 1.0):
            raise ValueError(f"active.ceiling.max_violation_rate must be in [0, 1], got {self.max_violation_rate!r}")

    @classmethod
    def from_dict(cls, values: Mapping | None) -> CeilingSettings:
        values = dict(values or {})
        known = {"tolerance", "max_violation_rate", "compare_with"}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"active.ceiling: unknown key(s) {unknown}; known keys: {', '.join(sorted(known))}")
        if "compare_with" in values:
            values["compare_with"] = tuple(str(v) for v in values["compare_with"] or ())
        return cls(**values)


@dataclass(frozen=True)
class Violation:
    """A visited view outside its case's pre-scanned range: ``side`` ``above_max`` or ``below_min``."""

    env: str
    policy: str
    case_id: str
    label: int
    step: int
    pose: str
    score: float
    bound: float
    side: str


@dataclass
class Outcomes:
    """One policy's decisions with a budget of ``budget`` moves over a set of cases, against the pre-scan
    (``findable`` … ``clear_efficiency`` None where no case of the set was pre-scanned)."""

    budget: int
    threshold: float
    n: int
    defective: int
    normal: int
    accuracy: float
    tpr: float
    tnr: float
    true_positives: int
    true_negatives: int
    findable: int | None = None
    found: int | None = None  # true positives among the findable cases
    efficiency: float | None = None  # found / findable
    clearable: int | None = None
    cleared: int | None = None  # true negatives among the clearable cases
    clear_efficiency: float | None = None  # cleared / clearable
    unscanned: int = 0  # completed cases without a pre-scan (not counted as findable or clearable)
    nuisance: int = 0  # normal test cases of kind nuisance
    nuisance_false_positives: int = 0
    fpr_nuisance: float = math.nan
    fpr_calibration: float = math.nan  # the rate the threshold was calibrated at

    def to_dict(self) -> dict:
        return json_safe(asdict(self))


@dataclass
class PolicyCeiling:
    """One (environment, policy): outcomes per budget, its violations and the McNemar p-values after T moves."""

    env: str
    policy: str
    protocol: str
    upper_bound: bool
    budgets: list[Outcomes] = field(default_factory=list)
    violations: list[Violation] = field(default_factory=list)
    mcnemar_p: dict[str, float] = field(default_factory=dict)  # reference policy -> exact McNemar p after T moves

    def at(self, budget: int) -> Outcomes:
        return self.budgets[budget]

    def to_dict(self) -> dict:
        """The headline numbers after T moves at the top level, every budget under ``budgets``."""
        last = self.budgets[-1].to_dict() if self.budgets else {}
        return json_safe({
            "env": self.env,
            "policy": self.policy,
            "protocol": self.protocol,
            "upper_bound": self.upper_bound,
            **{k: v for k, v in last.items() if k != "budget"},
            "max_moves": len(self.budgets) - 1,
            "violations": len(self.violations),
            "mcnemar_p": dict(self.mcnemar_p),
            "budgets": [b.to_dict() for b in self.budgets],
        })


@dataclass
class GroupCeiling:
    """One (environment, policy) restricted to one hard-case kind or one defect type."""

    env: str
    policy: str
    by: str  # kind | defect_type
    group: str
    budgets: list[Outcomes] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"env": self.env, "policy": self.policy, "by": self.by, "group": self.group,
                "budgets": [b.to_dict() for b in self.budgets]}


@dataclass
class EnvCeiling:
    """Every policy of one environment, its violations and whether they invalidate the run."""

    env: str
    policies: dict[str, PolicyCeiling] = field(default_factory=dict)
    per_kind: list[GroupCeiling] = field(default_factory=list)
    per_defect_type: list[GroupCeiling] = field(default_factory=list)
    prescanned: int = 0  # test cases with a pre-scan
    defective: int = 0  # defective test cases (of any policy's records)
    defective_with_violation: int = 0  # of them, those with a visited view above their pre-scan maximum
    violation_rate: float = math.nan
    max_violation_rate: float = 0.02
    invalid: bool = False

    def violations(self) -> list[Violation]:
        return [v for p in self.policies.values() for v in p.violations]

    def to_dict(self) -> dict:
        return json_safe({
            "env": self.env,
            "prescanned": self.prescanned,
            "defective": self.defective,
            "defective_with_violation": self.defective_with_violation,
            "violation_rate": self.violation_rate,
            "max_violation_rate": self.max_violation_rate,
            "invalid": self.invalid,
            "policies": {name: p.to_dict() for name, p in self.policies.items()},
            "per_kind": [g.to_dict() for g in self.per_kind],
            "per_defect_type": [g.to_dict() for g in self.per_defect_type],
            "violations": [asdict(v) for v in self.violations()],
        })


def _share(part: int, whole: int) -> float:
    return part / whole if whole else math.nan


def findable(scan: CasePrescan, budget: int, threshold: float) -> bool:
    """A defective case some policy deciding at visited views could flag with ``budget`` moves."""
    return scan.highest(budget) > threshold


def clearable(scan: CasePrescan, budget: int, threshold: float, protocol: str) -> bool:
    """A normal case whose decision can stay at or below ``threshold``: the start under ``evidence`` (a maximum
    that includes it), the lowest reachable view under the rules that decide at one view."""
    value = scan.lowest(0) if protocol == "evidence" else scan.lowest(budget)
    return value <= threshold


def outcomes(
    results: Sequence[CaseResult],
    budget: int,
    threshold: float,
    protocol: str,
    prescans: Mapping[str, CasePrescan] | None,
    fpr_calibration: float = math.nan,
) -> Outcomes:
    """Accuracy, TPR, TNR, findable / found / efficiency, clearable / cleared and the nuisance FPR of ``results``
    decided with ``budget`` moves at ``threshold`` (``prescans``: case id -> pre-scan; None: none)."""
    done = [r for r in results if r.failure is None and len(r.decisions) > budget]
    defective = [r for r in done if r.label]
    normal = [r for r in done if not r.label]
    tp = sum(r.decisions[budget] == 1 for r in defective)
    tn = sum(r.decisions[budget] == 0 for r in normal)
    nuisance = [r for r in normal if r.kind == "nuisance"]
    nuisance_fp = sum(r.decisions[budget] == 1 for r in nuisance)
    out = Outcomes(
        budget, float(threshold), len(done), len(defective), len(normal), _share(tp + tn, len(done)),
        _share(tp, len(defective)), _share(tn, len(normal)), tp, tn,
        nuisance=len(nuisance), nuisance_false_positives=nuisance_fp,
        fpr_nuisance=_share(nuisance_fp, len(nuisance)), fpr_calibration=float(fpr_calibration),
    )
    scans = {r.case_id: (prescans or {}).get(r.case_id) for r in done}
    scanned = {cid: s for cid, s in scans.items() if s is not None and s.failure is None and s.start is not None}
    out.unscanned = len(done) - len(scanned)
    if not scanned or not math.isfinite(threshold):
        return out
    found_in = [r for r in defective if r.case_id in scanned and findable(scanned[r.case_id], budget, threshold)]
    clear_in = [r for r in normal
                if r.case_id in scanned and clearable(scanned[r.case_id], budget, threshold, protocol)]
    out.findable, out.clearable = len(found_in), len(clear_in)
    out.found = sum(r.decisions[budget] == 1 for r in found_in)
    out.cleared = sum(r.decisions[budget] == 0 for r in clear_in)
    out.efficiency, out.clear_efficiency = _share(out.found, out.findable), _share(out.cleared, out.clearable)
    return out


def violations(results: Sequence[CaseResult], prescans: Mapping[str, CasePrescan], tolerance: float) -> list[Violation]:
    """Every visited view of ``results`` scoring above its case's pre-scan maximum (or below its minimum) by more
    than ``tolerance`` (cases without a pre-scan are skipped)."""
    found = []
    for r in results:
        scan = prescans.get(r.case_id)
        if r.failure is not None or scan is None or scan.failure is not None:
            continue
        high, low = scan.highest(1), scan.lowest(1)
        if not math.isfinite(high):
            continue
        for j, step in enumerate(r.steps):
            side, bound = None, math.nan
            if step.score > high + tolerance:
                side, bound = "above_max", high
            elif step.score < low - tolerance:
                side, bound = "below_min", low
            if side is not None:
                found.append(Violation(r.env, r.policy, r.case_id, int(r.label), j, Pose.from_dict(step.pose).key,
                                       float(step.score), float(bound), side))
    return found


def _thresholds(calibration: Mapping | None, policy: str, max_moves: int) -> list[float]:
    values = list(((calibration or {}).get("thresholds") or {}).get(policy) or [])
    values = [math.nan if v is None else float(v) for v in values]
    return (values + [math.nan] * (max_moves + 1))[: max_moves + 1]


def env_ceiling(
    env: str,
    by_policy: Mapping[str, Sequence[CaseResult]],
    calibration: Mapping | None,
    prescans: Mapping[str, CasePrescan] | None,
    max_moves: int,
    settings: CeilingSettings | None = None,
) -> EnvCeiling:
    """Every policy of ``env`` against the pre-scan (``calibration``: the env's calibration dict — thresholds per
    policy and budget, ``false_positive_rate``; ``prescans`` None or empty: the pre-scan columns stay None)."""
    settings = settings or CeilingSettings()
    prescans = prescans or {}
    fpr = float((calibration or {}).get("false_positive_rate", math.nan))
    out = EnvCeiling(env, max_violation_rate=float(settings.max_violation_rate))
    for name, results in by_policy.items():
        if not results:
            continue
        protocol = results[0].protocol
        thresholds = _thresholds(calibration, name, max_moves)
        row = PolicyCeiling(env, name, protocol, name == "oracle" or protocol == "oracle")
        row.budgets = [outcomes(results, k, thresholds[k], protocol, prescans, fpr) for k in range(max_moves + 1)]
        row.violations = violations(results, prescans, float(settings.tolerance)) if prescans else []
        for other in settings.compare_with:
            if other != name and other in by_policy:
                row.mcnemar_p[other] = float(compare(list(results), list(by_policy[other]), max_moves)["p_value"])
        out.policies[name] = row
        for attribute, groups in (("kind", out.per_kind), ("defect_type", out.per_defect_type)):
            for group in sorted({str(getattr(r, attribute) or "unknown") for r in results}):
                subset = [r for r in results if str(getattr(r, attribute) or "unknown") == group]
                groups.append(GroupCeiling(env, name, attribute, group, [
                    outcomes(subset, k, thresholds[k], protocol, prescans, fpr) for k in range(max_moves + 1)]))
    defective = {r.case_id for rs in by_policy.values() for r in rs if r.label and r.failure is None}
    flagged = {v.case_id for v in out.violations() if v.label and v.side == "above_max"}
    out.prescanned = len({r.case_id for rs in by_policy.values() for r in rs} & set(prescans))
    out.defective, out.defective_with_violation = len(defective), len(flagged & defective)
    out.violation_rate = _share(out.defective_with_violation, out.defective)
    out.invalid = bool(prescans) and out.violation_rate > settings.max_violation_rate
    return out


def ceilings(
    results: Mapping[str, Mapping[str, Sequence[CaseResult]]],
    calibrations: Mapping[str, Mapping],
    prescans: Mapping[str, Mapping[str, CasePrescan]] | None,
    max_moves: int,
    settings: CeilingSettings | None = None,
) -> dict[str, EnvCeiling]:
    """:func:`env_ceiling` of every environment of ``results`` (env -> policy -> cases)."""
    return {
        env: env_ceiling(env, by_policy, calibrations.get(env), (prescans or {}).get(env), max_moves, settings)
        for env, by_policy in results.items()
    }
