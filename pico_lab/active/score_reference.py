"""One score scale across classes and lights: each view's anomaly score standardised by the normal
calibration starts of the same class under the same light.

Why: one decision threshold serves every case of an environment, but a detector's score of a *normal* view
moves with the light and the class. With PatchCore on the sim arm's hard-case rigs, normal views scored
0.95–1.11 under the shadow rig X02 and 0.73–0.88 under the glare rig X01, where a view showing 522 defect
pixels scored 0.91: a threshold pooled over both rigs flags none of X01's defects. A robot cell knows its
own lights and the class it was told to inspect, so the reference is fixed per (class, light) on normal
objects that are not test objects, like every other threshold of the loop
(:mod:`pico_lab.active.calibration`):

    z = (s - mean_c) / std_c,   c = the cell of the case's ``by`` keys (e.g. class and light),

with mean and std over the calibration cases' starting-view scores in that cell. A cell with fewer than
``min_cases`` scores (a light held out of calibration, say) falls back to the cell of the keys before it
(class only), then to all calibration starts; :meth:`ScoreReference.level` tells which was used.
``by: []`` standardises every score by the same mean and std: a monotone map, so decisions equal the raw
scores'. The standardisation is affine per cell, so within a case (one class, one light) it never changes
which view scores highest.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

KEYS = ("category", "rig")  # what a cell may be keyed by: the case's class and light


def _cell(values: dict[str, str], by: Sequence[str]) -> str:
    return "/".join(values[k] for k in by)


def _levels(by: Sequence[str]) -> list[tuple[str, list[str]]]:
    """(level name, its keys) from the full key down to none (``all``): the fallback order."""
    return [("/".join(by[:depth]) or "all", list(by[:depth])) for depth in range(len(by), -1, -1)]


def check_settings(by, min_cases) -> tuple[list[str], int]:
    """``active.score_reference``'s ``by`` (distinct keys among :data:`KEYS`, or none) and ``min_cases`` (>= 2)."""
    if isinstance(by, str) or by is None or any(k not in KEYS for k in by) or len(set(by)) != len(by):
        raise ValueError(f"active.score_reference.by must list distinct keys among {list(KEYS)} (or be []), got {by!r}")
    if isinstance(min_cases, bool) or not isinstance(min_cases, int) or min_cases < 2:
        raise ValueError(f"active.score_reference.min_cases must be an integer >= 2 (a std needs 2), got {min_cases!r}")
    return [str(k) for k in by], min_cases


@dataclass
class ScoreReference:
    """Mean and std of normal calibration scores per cell (``cells[level][cell] = [mean, std, n]``)."""

    by: list[str]
    min_cases: int
    cells: dict[str, dict[str, list[float]]] = field(default_factory=dict)

    @classmethod
    def fit(
        cls,
        scores: Sequence[float],
        categories: Sequence[str],
        rigs: Sequence[str],
        by: Sequence[str] = KEYS,
        min_cases: int = 5,
    ) -> ScoreReference:
        """From the normal calibration starts: their scores with each case's class and light (NaN scores of
        failed cases are left out)."""
        by, min_cases = check_settings(by, min_cases)
        if not len(scores) == len(categories) == len(rigs):
            raise ValueError(f"{len(scores)} scores for {len(categories)} categories and {len(rigs)} rigs")
        rows = [({"category": c, "rig": r}, float(s)) for s, c, r in zip(scores, categories, rigs)
                if math.isfinite(float(s))]
        if len(rows) < 2:
            raise ValueError(f"the score reference needs at least 2 scored normal calibration starts, got {len(rows)}")
        cells: dict[str, dict[str, list[float]]] = {}
        for level, keys in _levels(by):  # the full key, then fewer keys, down to all starts
            grouped: dict[str, list[float]] = defaultdict(list)
            for values, s in rows:
                grouped[_cell(values, keys)].append(s)
            cells[level] = {
                name: [float(np.mean(v)), float(np.std(v, ddof=1)), len(v)]
                for name, v in sorted(grouped.items()) if len(v) >= min_cases or not keys
            }
        return cls(by, min_cases, cells)

    def _lookup(self, category: str, rig: str) -> tuple[str, list[float]]:
        values = {"category": category, "rig": rig}
        for level, keys in _levels(self.by):
            found = self.cells.get(level, {}).get(_cell(values, keys))
            if found is not None:
                return level, found
        raise KeyError("the score reference has no 'all' cell (was it fitted?)")

    def level(self, category: str, rig: str) -> str:
        """Which cell standardises a case of this class and light (e.g. ``category/rig``, ``category``, ``all``)."""
        return self._lookup(category, rig)[0]

    def standardise(self, score: float, category: str, rig: str) -> float:
        _, (mean, std, _) = self._lookup(category, rig)
        return (float(score) - mean) / max(std, 1e-12)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> ScoreReference:
        return cls(**values)
