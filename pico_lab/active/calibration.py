"""tau, the U prior and every policy's decision thresholds — from normal trajectories only (no test case tunes them).

Calibration cases are normal objects that are not test objects (sim arm: new objects from a separate seed
namespace; replay: the validation split), each at a starting pose under a light of the calibration rigs.

1. The **passive** pass scores their starting views: tau (per uncertainty kind, ``eq7`` and ``map``) is the
   ``tau_quantile`` of U over them, and the prior E[U(view, light)] of ``uncertainty_greedy`` the mean U per
   (pose, light). Their scores also fix the score reference
   (:class:`~pico_lab.active.score_reference.ScoreReference`): from here on every score is standardised by
   the normal starts of the same class and light, so one threshold serves every light of the cell.
2. Every policy then runs its own loop on the same cases with the thresholds at +inf (so the evidence stop
   never fires and each normal trajectory runs its course); the threshold for a budget of k moves is the
   ``1 - false_positive_rate`` quantile (``higher`` order statistic) of the policy's decision statistic with k
   moves. A max over k views has a different null distribution than one view, so each (policy, k) gets its
   own. Positive evidence only ends a trajectory early where it would already be decided anomalous, so the
   test-time false-positive rate on such normal objects is the calibrated one.

Nothing here reads ground truth beyond the premise of one-class calibration (every calibration case is a
normal object, checked): no mask, defect statistic or glare / shadow share of a calibration case enters tau,
the prior, a threshold or the map U's reduction (:func:`resolve_reduction`: fixed in the config).
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from pico_lab.active.poses import Pose

KINDS = ("eq7", "map")


@dataclass
class Calibration:
    tau: dict[str, float]  # uncertainty kind -> tau
    tau_quantile: float
    false_positive_rate: float
    cases: int
    rigs: list[str]
    objects: list[str] = field(default_factory=list)
    prior: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)  # kind -> light -> view -> mean U
    thresholds: dict[str, list[float]] = field(default_factory=dict)  # policy -> threshold per budget k
    uncertainty_quantiles: dict[str, dict[str, float]] = field(default_factory=dict)
    reduction: dict = field(default_factory=dict)  # the map U's reduction and its rule (resolve_reduction)
    score_reference: dict = field(default_factory=dict)  # ScoreReference.to_dict(): scores per class and light

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> Calibration:
        return cls(**values)

    def prior_for(self, kind: str) -> dict[str, dict[str, float]]:
        return self.prior.get(kind, {})


def start_calibration(
    results: Sequence, tau_quantile: float, false_positive_rate: float, rigs: Sequence[str]
) -> Calibration:
    """tau and the prior from the starting views of the calibration cases (``results``: a passive pass)."""
    if not 0.0 < tau_quantile < 1.0:
        raise ValueError(f"active.tau_quantile must be in (0, 1), got {tau_quantile}")
    if not 0.0 < false_positive_rate < 1.0:
        raise ValueError(f"active.false_positive_rate must be in (0, 1), got {false_positive_rate}")
    done = [r for r in results if r.failure is None and r.steps]
    if not done:
        raise ValueError("no calibration case could be scored: tau and the thresholds need normal trajectories")
    abnormal = [r.case_id for r in done if r.label]
    if abnormal:
        raise ValueError(f"calibration cases must be normal objects; {len(abnormal)} are not, e.g. {abnormal[0]}")
    tau, prior, quantiles = {}, {}, {}
    for kind in KINDS:
        values = np.array([r.steps[0].uncertainties[kind] for r in done])
        tau[kind] = float(np.quantile(values, tau_quantile))
        quantiles[kind] = {f"q{int(q * 100):02d}": float(np.quantile(values, q)) for q in (0.05, 0.5, 0.9, 0.95)}
        cells: dict[tuple[str, str], list[float]] = defaultdict(list)
        for r in done:
            view = Pose.from_dict(r.steps[0].pose).view
            cells[(r.rig, view)].append(r.steps[0].uncertainties[kind])
        table: dict[str, dict[str, float]] = defaultdict(dict)
        for (light, view), vals in sorted(cells.items()):
            table[light][view] = float(np.mean(vals))
        prior[kind] = dict(table)
    return Calibration(
        tau=tau,
        tau_quantile=float(tau_quantile),
        false_positive_rate=float(false_positive_rate),
        cases=len(done),
        rigs=sorted(set(rigs)),
        objects=sorted({f"{r.category}/{r.object}" for r in done}),
        prior=prior,
        uncertainty_quantiles=quantiles,
    )


def normal_threshold(normal_scores, false_positive_rate: float) -> float:
    """The ``1 - false_positive_rate`` quantile of normal scores (the next value up: at most that share of
    the normal calibration cases lie above it); non-finite scores are left out."""
    scores = np.asarray(normal_scores, float)
    return float(np.quantile(scores[np.isfinite(scores)], 1.0 - false_positive_rate, method="higher"))


def decision_thresholds(results: Sequence, max_moves: int, false_positive_rate: float) -> list[float]:
    """Per budget k = 0..max_moves: the ``1 - false_positive_rate`` quantile of the decision statistic of a
    policy's normal calibration trajectories (run with thresholds at +inf)."""
    done = [r for r in results if r.failure is None and r.statistics]
    if not done:
        raise ValueError("no calibration trajectory completed: the decision thresholds cannot be fixed")
    if any(r.label for r in done):
        raise ValueError("decision thresholds must come from normal trajectories only")
    stats = np.array([r.statistics[: max_moves + 1] for r in done], float)
    out = [normal_threshold(stats[:, k], false_positive_rate) for k in range(max_moves + 1)]
    if any(math.isnan(t) for t in out):
        raise ValueError("a calibration statistic is NaN")
    return out


REDUCTIONS = ("mean", "top")  # as pico_lab.active.uncertainty.REDUCTIONS (that module imports torch)
REDUCTION_DEFAULT = "top"
LEGACY_AUTO = "auto"  # the former rule's value; configs of earlier runs still carry it


def resolve_reduction(configured: str) -> dict:
    """The map U's reduction (``active.uncertainty.reduction``): fixed in the config, never fitted.

    Sec. 3.6 of the paper asks U to flag the environmental nuisances (specular glare, shadow) that hide a
    defect; Eq. 7 sums the error over every pixel. Such a nuisance covers a few per cent of the object (a
    normal view counts as hard from 3 % glare, :class:`~pico_lab.active.hard_cases.HardCaseCriteria`): in
    the ``mean`` of the map it weighs by its share of the object's pixels, in ``top`` (the mean of the
    ``top_fraction`` largest values, :func:`pico_lab.active.uncertainty.map_uncertainty`) by its share of
    that top part, ten times more at ``top_fraction`` 0.1. So ``top`` is the default. No calibration
    object's ground truth (glare or shadow shares, masks) decides it: a threshold fitted on normal objects
    then depends on their images and the detector only. ``auto`` (configs written when the reduction was
    picked by the calibration objects' glare/shadow truth) reads as ``top`` so those runs' configs still
    compose; a new run given it does not consult any truth either."""
    if configured == LEGACY_AUTO:
        return {"chosen": REDUCTION_DEFAULT, "configured": LEGACY_AUTO,
                "rule": f"fixed default {REDUCTION_DEFAULT!r} (legacy 'auto' maps to it; no ground truth read)"}
    if configured not in REDUCTIONS:
        raise ValueError(f"active.uncertainty.reduction={configured!r}; expected one of {REDUCTIONS} "
                         f"(or the legacy {LEGACY_AUTO!r}, read as {REDUCTION_DEFAULT!r})")
    return {"chosen": configured, "configured": configured, "rule": "configured"}


def use_reduction(starts: Sequence, reduction: str) -> None:
    """Set every step's ``map`` U of ``starts`` to the ``reduction`` chosen after they were scored."""
    for r in starts:
        for step in r.steps:
            step.uncertainties["map"] = step.uncertainties[f"map_{reduction}"]
