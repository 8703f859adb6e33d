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
    reduction: dict = field(default_factory=dict)  # the map U's reduction and how it was chosen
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


def _auroc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Probability that a positive outranks a negative (ties count half): the Mann-Whitney AUROC."""
    from scipy.stats import rankdata

    pos, neg = int(labels.sum()), int((~labels).sum())
    if not pos or not neg:
        return math.nan
    ranks = rankdata(scores)
    return float((ranks[labels].sum() - pos * (pos + 1) / 2) / (pos * neg))


def choose_reduction(starts: Sequence, cases: Sequence, glare_fraction: float = 0.03,
                     shadow_fraction: float = 0.3, default: str = "top") -> dict:
    """The map U's reduction (``mean`` | ``top``) that best flags the nuisance among the calibration cases'
    starting views: AUROC of U for "the normal object is under glare (>= ``glare_fraction`` of its pixels) or
    in shadow (>= ``shadow_fraction``)" per the calibration cases' own ground truth (non-test objects). With one
    class only, ``default``."""
    truth = {c.case_id: c.truth.get("start") or {} for c in cases}
    done = [r for r in starts if r.failure is None and r.steps and r.case_id in truth]
    flags = np.array([truth[r.case_id].get("object_glare", 0.0) >= glare_fraction
                      or truth[r.case_id].get("object_shadow", 0.0) >= shadow_fraction for r in done])
    aurocs = {}
    for reduction in ("mean", "top"):
        values = np.array([r.steps[0].uncertainties[f"map_{reduction}"] for r in done])
        aurocs[reduction] = _auroc(values, flags) if len(done) else math.nan
    known = {k: v for k, v in aurocs.items() if not math.isnan(v)}
    chosen = max(known, key=known.get) if known else default
    return {"chosen": chosen, "auroc_nuisance": aurocs, "nuisance_starts": int(flags.sum()), "starts": len(done),
            "rule": "max AUROC of U for nuisance vs clean calibration starts" if known else "default (one class)"}


def use_reduction(starts: Sequence, reduction: str) -> None:
    """Set every step's ``map`` U of ``starts`` to the ``reduction`` chosen after they were scored."""
    for r in starts:
        for step in r.steps:
            step.uncertainties["map"] = step.uncertainties[f"map_{reduction}"]
