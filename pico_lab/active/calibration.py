"""tau, the U prior and every policy's decision thresholds — from normal trajectories only (issue #22, item 4).

Calibration cases are normal objects that are not test objects (sim arm: new objects from a separate seed
namespace; replay: the validation split), each at a starting pose under a light of the calibration rigs.

1. The **passive** pass scores their starting views: tau (per uncertainty kind, ``eq7`` and ``map``) is the
   ``tau_quantile`` of U over them, and the prior E[U(view, light)] of ``uncertainty_greedy`` the mean U per
   (pose, light).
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


def decision_thresholds(results: Sequence, max_moves: int, false_positive_rate: float) -> list[float]:
    """Per budget k = 0..max_moves: the ``1 - false_positive_rate`` quantile of the decision statistic of a
    policy's normal calibration trajectories (run with thresholds at +inf)."""
    done = [r for r in results if r.failure is None and r.statistics]
    if not done:
        raise ValueError("no calibration trajectory completed: the decision thresholds cannot be fixed")
    if any(r.label for r in done):
        raise ValueError("decision thresholds must come from normal trajectories only")
    stats = np.array([r.statistics[: max_moves + 1] for r in done], float)
    out = [float(np.quantile(stats[:, k], 1.0 - false_positive_rate, method="higher")) for k in range(max_moves + 1)]
    if any(math.isnan(t) for t in out):
        raise ValueError("a calibration statistic is NaN")
    return out
