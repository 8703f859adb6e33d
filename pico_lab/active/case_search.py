"""The hard-case search every environment runs, from ground truth only: the quotas, the bookkeeping of each
surveyed object's pick, and the ending (the generator statistics, too few cases, the interleaved case list).

An environment surveys its objects its own way (recorded views, or live renders at every candidate pose) and
hands each object's per-pose statistics to :meth:`HardCaseSearch.pick`; the rules that decide a hard
starting view are those of :mod:`pico_lab.active.hard_cases`. Half the cases are normal (``nuisance``), the
defective half split between ``hidden`` and ``washed_out`` (:func:`~pico_lab.active.hard_cases.kind_quotas`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pico_lab.active.cases import Case, interleave, kind_of
from pico_lab.active.env import TooFewCases
from pico_lab.active.hard_cases import HardCaseCriteria, defect_visible, kind_quotas, lacking_kinds, pick_hard_start

#: ``message(defective found, normal found, stats)``: the environment's one-line account of a shortfall.
ShortfallMessage = Callable[[int, int, dict], str]


@dataclass(frozen=True)
class HardStart:
    """The hard starting view picked for one surveyed object: its candidate pose's key, why it is hard
    (``occluded`` / ``glare`` / ``shadow``), the case's kind and its ground truth (``Case.truth``: the start's
    statistics, every pose's, and the poses where the defect is visible)."""

    pose_key: str
    reason: str
    kind: str
    truth: dict


class HardCaseSearch:
    """The state of one environment's search for ``num_cases`` hard cases.

    ``counters``: the environment's own failure counters (0 at the start, after ``surveyed``,
    ``no_hard_start`` and ``not_solvable``); what it adds to :attr:`stats` later follows ``reasons``."""

    def __init__(
        self,
        env: str,
        num_cases: int,
        criteria: HardCaseCriteria,
        counters: tuple[str, ...] = (),
    ) -> None:
        self.env, self.num_cases, self.criteria = env, int(num_cases), criteria
        self.quotas = kind_quotas(self.num_cases)
        self.wanted = {1: self.quotas["hidden"] + self.quotas["washed_out"], 0: self.quotas["nuisance"]}
        self.found: dict[int, list[Case]] = {1: [], 0: []}
        self.counts: dict[str, int] = {}
        self.stats: dict = {"surveyed": 0, "no_hard_start": 0, "not_solvable": 0, **dict.fromkeys(counters, 0),
                            "reasons": {}}
        self._start = time.perf_counter()

    @property
    def complete(self) -> bool:
        """Every label has its wanted number of cases."""
        return all(len(self.found[k]) >= self.wanted[k] for k in self.wanted)

    def wants(self, label: int) -> bool:
        """Cases of ``label`` are still short of the wanted number."""
        return len(self.found[label]) < self.wanted[label]

    def lacking(self, label: int) -> tuple[str, ...]:
        """The kinds of ``label`` still short of their quota, the most lacking first."""
        return lacking_kinds(self.quotas, self.counts, label)

    def pick(
        self, per_pose: dict[str, dict], label: int, rng: np.random.Generator, kinds: tuple[str, ...], status: str
    ) -> HardStart | None:
        """One surveyed object's hard starting view, drawn with ``rng`` among ``kinds`` (in order of preference,
        :func:`~pico_lab.active.hard_cases.pick_hard_start`) and counted by kind and by ``status:reason``; None
        (counted as not solvable or without a hard start) when there is none. The environment makes its
        :class:`Case` of it and :meth:`add` s it."""
        picked = pick_hard_start(per_pose, label, self.criteria, rng, kinds)
        if picked is None:
            solvable = any(defect_visible(s, self.criteria) for s in per_pose.values())
            self.stats["not_solvable" if label and not solvable else "no_hard_start"] += 1
            return None
        pose_key, reason = picked
        kind = kind_of(label, reason)
        self.counts[kind] = self.counts.get(kind, 0) + 1
        reasons = self.stats["reasons"]
        reasons[f"{status}:{reason}"] = reasons.get(f"{status}:{reason}", 0) + 1
        visible = [key for key, s in per_pose.items() if defect_visible(s, self.criteria)] if label else []
        return HardStart(pose_key, reason, kind, {"start": per_pose[pose_key], "poses": per_pose,
                                                  "visible_poses": visible})

    def add(self, case: Case) -> None:
        """A case made of a :meth:`pick`, in the order found."""
        self.found[case.label].append(case)

    def finish(self, message: ShortfallMessage, **more: object) -> tuple[list[Case], dict]:
        """The cases (defective and normal alternated, ids ``<env>-0000``…) and the generator statistics (``kinds``,
        then ``more``, then ``seconds``); :class:`~pico_lab.active.env.TooFewCases` with what was found when a label
        is short of its wanted number."""
        self.stats["kinds"] = self.counts
        self.stats.update(more)
        self.stats["seconds"] = round(time.perf_counter() - self._start, 1)
        if not self.complete:
            raise TooFewCases(
                message(len(self.found[1]), len(self.found[0]), self.stats), self.found, self.wanted, self.stats
            )
        return interleave(self.found, self.env), self.stats
