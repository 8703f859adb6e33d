"""A paper claim checked on a sweep: paired per-seed differences of two methods' class means.

A claim reads "``target`` − ``reference`` ≥ ``margin`` points of ``metric``" (paper Table 1: PiCo − Dinomaly
= +3.7 O-AUROC; Table 2: (d) above (a)–(c)). Each seed that both methods finished gives one difference of
class means (the same seed, so the same data order and initialisation draw); their mean and the two-sided
95 % Student-t interval decide the verdict:

- ``holds``: the whole interval is at or above the margin;
- ``does not hold``: the whole interval is below it;
- ``not resolved``: the interval contains the margin (the difference is within the seed spread), or fewer
  than two seeds are paired.

A claim may read a metrics block instead of the top level (``block``: ``shifted``, ``in_distribution``,
``per_illumination.I04``; schema in :mod:`pico_lab.evaluation.evaluate`), and with ``minus_block`` it is a
difference of differences: per seed s, Δ(s) = [target(block, s) − target(minus_block, s)] −
[reference(block, s) − reference(minus_block, s)], e.g. "PiCo loses less than Dinomaly under held-out light"
(block ``shifted``, minus_block ``in_distribution``). The four values of a seed come from the same two jobs,
so the pairing, the interval and the verdict are those above.
"""

from __future__ import annotations

from dataclasses import dataclass

import pandas as pd

from pico_lab.reports.tables import interval_half_width

HOLDS, FAILS, OPEN = "holds", "does not hold", "not resolved"


@dataclass(frozen=True)
class Claim:
    """``target`` − ``reference`` ≥ ``margin`` points (percent) of ``metric``; ``source``: where it is stated;
    ``block`` / ``minus_block``: the metrics block(s) compared (module docstring; null ``block``: the table's)."""

    target: str
    reference: str
    metric: str = "O-AUROC"
    margin: float = 0.0
    source: str = ""
    block: str | None = None
    minus_block: str | None = None

    def statement(self, labels: dict[str, str], digits: int = 1) -> str:
        """The claim as a line of the claims table."""
        target, reference = labels.get(self.target, self.target), labels.get(self.reference, self.reference)
        bound = f"≥ {self.margin:+.{digits}f} {self.metric}"
        if self.minus_block:
            return f"({target} − {reference}) on {self.block or 'all'} − on {self.minus_block} {bound}"
        return f"{target} − {reference} {bound}" + (f" on {self.block}" if self.block else "")


@dataclass(frozen=True)
class ClaimCheck:
    claim: Claim
    differences: dict  # seed -> target − reference, in points
    mean: float | None
    half_width: float | None  # of the 95 % t-interval; None for fewer than two seeds

    @property
    def verdict(self) -> str:
        if self.mean is None or self.half_width is None:
            return OPEN
        if self.mean - self.half_width >= self.claim.margin:
            return HOLDS
        if self.mean + self.half_width < self.claim.margin:
            return FAILS
        return OPEN


def check_claim(claim: Claim, target_means: dict, reference_means: dict) -> ClaimCheck:
    """Pair the two methods' per-seed class means (fractions, seed -> value) on the seeds both have."""
    seeds = sorted(set(target_means) & set(reference_means))
    differences = {seed: 100.0 * (target_means[seed] - reference_means[seed]) for seed in seeds}
    values = list(differences.values())
    mean = sum(values) / len(values) if values else None
    return ClaimCheck(claim, differences, mean, interval_half_width(values))


def within_seed_difference(minuend: dict, subtrahend: dict) -> dict:
    """Seed -> ``minuend[seed]`` − ``subtrahend[seed]`` on the seeds both have (one method, two blocks)."""
    return {seed: minuend[seed] - subtrahend[seed] for seed in sorted(set(minuend) & set(subtrahend))}


def claims_frame(checks: list[ClaimCheck], labels: dict[str, str], digits: int = 1) -> pd.DataFrame:
    """One row per claim: its statement, the per-seed differences, their mean ± 95 % t-interval, the verdict."""
    rows = []
    for check in checks:
        claim = check.claim
        per_seed = ", ".join(f"seed {seed}: {value:+.{digits}f}" for seed, value in check.differences.items())
        if check.mean is None:
            mean = "n/a"
        elif check.half_width is None:
            mean = f"{check.mean:+.{digits}f} (one seed)"
        else:
            interval = (check.mean - check.half_width, check.mean + check.half_width)
            mean = f"{check.mean:+.{digits}f} [{interval[0]:+.{digits}f}, {interval[1]:+.{digits}f}]"
        rows.append({
            "claim": claim.statement(labels, digits),
            "source": claim.source,
            "paired differences (points)": per_seed or "no seed in common",
            "mean [95 % t-interval]": mean,
            "verdict": check.verdict,
        })
    return pd.DataFrame(rows, columns=["claim", "source", "paired differences (points)", "mean [95 % t-interval]",
                                       "verdict"])
