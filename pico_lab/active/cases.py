"""Closed-loop cases: which object, which light, which starting pose — fixed before any model runs.

A case file (``cases.json``) is written by an environment's hard-case generator from simulator or
recorded ground truth only and carries its own generator settings and hash, so a run can show that
its cases did not depend on the model being evaluated.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

from pico_lab.active.poses import Pose


@dataclass(frozen=True)
class Case:
    """One closed-loop episode.

    ``label``: 1 when the object is defective (the decision is scored against it). ``reason``: why the
    starting view is hard (``occluded``/``glare``/``shadow`` for defective objects, ``glare``/``shadow`` for
    normal ones); ``kind``: ``hidden`` (defect self-occluded), ``washed_out`` (defect in view under glare or
    shadow) or ``nuisance`` (normal object under glare or shadow); calibration cases: ``calibration``.
    ``truth``: ground-truth statistics of the starting view and of every candidate pose.
    ``recipe``: what the environment needs to rebuild the case (object seed, record paths, ...).
    ``defect_type``: the defect's type (``scratch``, ``crack``, ``stain``, ``bump``, ``missing``) of a
    defective object where the environment knows it; empty for normal objects and where it is unknown.
    """

    case_id: str
    env: str
    category: str
    object: str
    label: int
    initial_pose: Pose
    rig: str
    reason: str
    truth: dict = field(default_factory=dict)
    recipe: dict = field(default_factory=dict)
    kind: str = ""
    defect_type: str = ""

    def to_dict(self) -> dict:
        return {
            "case_id": self.case_id,
            "env": self.env,
            "category": self.category,
            "object": self.object,
            "label": self.label,
            "initial_pose": self.initial_pose.to_dict(),
            "rig": self.rig,
            "reason": self.reason,
            "truth": self.truth,
            "recipe": self.recipe,
            "kind": self.kind,
            "defect_type": self.defect_type,
        }

    @classmethod
    def from_dict(cls, values: dict) -> Case:
        return cls(
            values["case_id"],
            values["env"],
            values["category"],
            values["object"],
            int(values["label"]),
            Pose.from_dict(values["initial_pose"]),
            values["rig"],
            values["reason"],
            dict(values.get("truth") or {}),
            dict(values.get("recipe") or {}),
            values["kind"] if "kind" in values else kind_of(int(values["label"]), values["reason"]),  # older files
            str(values.get("defect_type") or ""),  # older files: unknown
        )


def kind_of(label: int, reason: str) -> str:
    """The hard-case kind of a starting view's ``reason``."""
    if not label:
        return "nuisance"
    return "hidden" if reason == "occluded" else "washed_out"


def alternate_kinds(cases: list[Case]) -> list[Case]:
    """``cases`` round-robin over their kinds (in order of first appearance), so any prefix stays balanced."""
    by_kind: dict[str, list[Case]] = {}
    for case in cases:
        by_kind.setdefault(case.kind, []).append(case)
    out, queues = [], [list(v) for v in by_kind.values()]
    while any(queues):
        for queue in queues:
            if queue:
                out.append(queue.pop(0))
    return out


def interleave(found: dict[int, list[Case]], env: str) -> list[Case]:
    """Defective and normal cases alternated, the defective ones over their kinds (so that any prefix stays
    balanced), ids ``<env>-0000``…"""
    defective = alternate_kinds(found[1])
    cases = [c for pair in zip(defective, found[0]) for c in pair] + found[0][len(defective) :]
    return [dataclasses.replace(c, case_id=f"{env}-{k:04d}") for k, c in enumerate(cases)]


def settings_hash(settings: dict) -> str:
    """sha256 of the canonical JSON of the generator settings."""
    return hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()


def cases_payload(cases: list[Case], settings: dict, stats: dict) -> dict:
    """What a cases file holds: the generator settings (and their hash), its stats and the cases."""
    return {
        "settings": settings,
        "settings_hash": settings_hash(settings),
        "generator_stats": stats,
        "num_cases": len(cases),
        "cases": [c.to_dict() for c in cases],
    }


def write_cases(path: Path, cases: list[Case], settings: dict, stats: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = cases_payload(cases, settings, stats)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(payload, indent=1))
    tmp.replace(path)
    return path


def read_cases(path: Path, settings: dict | None = None) -> tuple[list[Case], dict]:
    """Cases and the file's payload; ``settings`` given: the file must have been made with them."""
    try:
        payload = json.loads(Path(path).read_text())
        cases = [Case.from_dict(c) for c in payload["cases"]]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ValueError(
            f"case file {path} cannot be read ({type(err).__name__}: {err}); expected a cases.json "
            "written by the active task"
        ) from err
    if settings is not None and payload.get("settings_hash") != settings_hash(settings):
        raise ValueError(
            f"case file {path} was generated with other settings (hash "
            f"{str(payload.get('settings_hash'))[:10]} != {settings_hash(settings)[:10]})"
        )
    return cases, payload
