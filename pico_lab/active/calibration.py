"""tau, the decision threshold and the U prior — all from normal validation data (issue #8, item 4).

- Decision threshold: the checkpoint's ``image_threshold``, the ``threshold_quantile`` (0.99) of the
  anomaly scores of the validation split, fixed by ``task=train`` (validation objects are normal
  *training* objects held out of fitting; test objects are never used).
- tau: the ``tau_quantile`` of U over the same validation images, scored here by the same scorer as
  the loop's observations. A view with U < tau looks as familiar as most normal validation views,
  so Algorithm 1 decides there.
- Prior E[U(pose, light)]: the mean U of the validation images per (view, illumination) — what the
  ``uncertainty_greedy`` policy expects before it has seen the object.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import asdict, dataclass, field

import numpy as np

from pico_lab.active.scorer import ModelScorer
from pico_lab.data.records import SampleRecord, read_rgb


@dataclass
class Calibration:
    tau: float
    tau_quantile: float
    threshold: float
    threshold_source: str  # "checkpoint" (fixed by task=train on validation) | "validation" (recomputed here)
    threshold_quantile: float
    split: str
    num_images: int
    objects: list[str] = field(default_factory=list)
    prior: dict[str, dict[str, float]] = field(default_factory=dict)  # illumination -> view -> mean U
    uncertainty_quantiles: dict[str, float] = field(default_factory=dict)
    recomputed_threshold: float = math.nan  # threshold_quantile of this run's validation scores (a check)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> Calibration:
        return cls(**values)


def calibrate(
    scorer: ModelScorer,
    records: list[SampleRecord],
    tau_quantile: float,
    checkpoint_threshold: float,
    threshold_quantile: float,
    split: str = "val",
) -> Calibration:
    """Score the normal ``records`` (a validation split) and derive tau, the threshold and the prior."""
    if not 0.0 < tau_quantile < 1.0:
        raise ValueError(f"active.tau_quantile must be in (0, 1), got {tau_quantile}")
    if not records:
        raise ValueError(
            f"the {split} split is empty: tau and the threshold need normal validation images "
            "(set data.val_fraction > 0)"
        )
    abnormal = [r.path for r in records if r.label or r.object_label]
    if abnormal:
        raise ValueError(f"calibration images must be normal; {len(abnormal)} are not, e.g. {abnormal[0]}")
    scored = scorer.score([np.ascontiguousarray(read_rgb(r.path)) for r in records], [r.category for r in records])
    u = np.array([s.uncertainty for s in scored])
    scores = np.array([s.score for s in scored])
    cells: dict[tuple[str, str], list[float]] = defaultdict(list)
    for record, value in zip(records, u):
        cells[(record.illumination, record.view)].append(float(value))
    prior: dict[str, dict[str, float]] = defaultdict(dict)
    for (light, view), values in sorted(cells.items()):
        prior[light][view] = float(np.mean(values))
    recomputed = float(np.quantile(scores, threshold_quantile))
    threshold, source = float(checkpoint_threshold), "checkpoint"
    if not math.isfinite(threshold):
        threshold, source = recomputed, "validation"
    return Calibration(
        tau=float(np.quantile(u, tau_quantile)),
        tau_quantile=tau_quantile,
        threshold=threshold,
        threshold_source=source,
        threshold_quantile=threshold_quantile,
        split=split,
        num_images=len(records),
        objects=sorted({f"{r.category}/{r.object}" for r in records}),
        prior=dict(prior),
        uncertainty_quantiles={f"q{int(q * 100):02d}": float(np.quantile(u, q)) for q in (0.05, 0.5, 0.9, 0.95, 0.99)},
        recomputed_threshold=recomputed,
    )
