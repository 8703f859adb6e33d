"""The active evaluation's accuracy per step with 95 % intervals, moves, U per step, and paired policy comparisons.

- Intervals: Wilson score interval for a binomial proportion (Wilson, JASA 1927; the interval
  recommended by Brown, Cai & DasGupta, Statistical Science 2001).
- Paired comparison of two policies on the same cases: exact McNemar test — a two-sided binomial
  test of the discordant pairs at p = 1/2 (McNemar, Psychometrika 1947).
Accuracies count completed cases; failed cases (the environment could not present the object, or
the policy broke the contract) are counted in their own column.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from scipy.stats import binomtest, norm

if TYPE_CHECKING:  # the records of pico_lab.active.loop; metrics import nothing of the loop at run time
    from pico_lab.active.loop import CaseResult


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    if n == 0:
        return math.nan, math.nan
    z = float(norm.ppf(0.5 + confidence / 2))
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def mcnemar_exact(a: Sequence[int], b: Sequence[int]) -> dict:
    """Exact McNemar test of paired 0/1 outcomes ``a`` vs ``b`` (same cases, same order)."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.shape != b.shape:
        raise ValueError(f"paired outcomes need equal lengths, got {a.shape} and {b.shape}")
    only_a, only_b = int((a & ~b).sum()), int((~a & b).sum())
    p = binomtest(only_a, only_a + only_b, 0.5).pvalue if only_a + only_b else 1.0
    return {"n": int(a.size), "only_first_correct": only_a, "only_second_correct": only_b, "p_value": float(p)}


def policy_summary(results: list[CaseResult], max_moves: int, confidence: float = 0.95) -> dict:
    """Numbers of one (env, policy) row (or of one hard-case kind: pass only its results)."""
    done = [r for r in results if r.failure is None]
    row: dict = {"n": len(done), "failures": len(results) - len(done)}
    for k in range(max_moves + 1):
        correct = sum(r.correct()[k] for r in done)
        low, high = wilson_interval(correct, len(done), confidence)
        row[f"acc@{k}"] = correct / len(done) if done else math.nan
        row[f"acc@{k}_low"], row[f"acc@{k}_high"] = low, high
        row[f"U@{k}"] = float(np.mean([r.uncertainty_at(k) for r in done])) if done else math.nan
    row["mean_moves"] = float(np.mean([r.moves for r in done])) if done else math.nan
    row["stops"] = {stop: sum(r.stop == stop for r in done) for stop in sorted({r.stop for r in done})}
    row["failed_moves"] = sum(len(r.failed_moves) for r in results)
    moves = [s.move for r in done for s in r.steps if s.move]
    settle = [m["settle_seconds"] for m in moves if m.get("settle_seconds")]
    errors = [m["orientation_error_deg"] for m in moves if m.get("orientation_error_deg") is not None]
    row["mean_settle_seconds"] = float(np.mean(settle)) if settle else math.nan  # simulated time per move
    row["max_orientation_error_deg"] = float(np.max(errors)) if errors else math.nan
    row["seconds_per_case"] = float(np.mean([r.seconds for r in results])) if results else math.nan
    return row


def percent_with_interval(value: float, low: float, high: float) -> str:
    if math.isnan(value):
        return "n/a"
    return f"{100 * value:.1f} [{100 * low:.1f}, {100 * high:.1f}]"


def paired_outcomes(results: list[CaseResult], k: int) -> dict[str, int]:
    """case id -> correct (0/1) at step ``k`` for completed cases."""
    return {r.case_id: r.correct()[k] for r in results if r.failure is None}


def compare(first: list[CaseResult], second: list[CaseResult], k: int) -> dict:
    """McNemar on the cases both policies completed."""
    a, b = paired_outcomes(first, k), paired_outcomes(second, k)
    common = sorted(set(a) & set(b))
    out = mcnemar_exact([a[c] for c in common], [b[c] for c in common])
    out["accuracy_first"] = float(np.mean([a[c] for c in common])) if common else math.nan
    out["accuracy_second"] = float(np.mean([b[c] for c in common])) if common else math.nan
    return out
