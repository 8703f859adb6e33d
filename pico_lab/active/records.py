"""The active evaluation's per-case records: ``results.jsonl`` (one :class:`CaseResult` dict per line) and
``prescan.jsonl`` (one :class:`~pico_lab.active.prescan.CasePrescan` per test and calibration case; runs made
before the pre-scan have none).

A run appends to the plain file as each case finishes (a stopped run keeps every finished case); committed
reference runs keep it gzipped (``results.jsonl.gz``) to stay small. Readers go through :func:`read_records`,
which takes either.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path
from typing import NamedTuple

from pico_lab.active.loop import CaseResult, StepRecord
from pico_lab.active.prescan import CasePrescan
from pico_lab.data.errors import DataError

RESULTS_FILE = "results.jsonl"
PRESCAN_FILE = "prescan.jsonl"
COMPRESSED_SUFFIX = ".gz"


class RecordFiles(NamedTuple):
    """Both forms of a run's record file, in the order readers try them."""

    plain: Path  # what a run appends to
    gzipped: Path  # what a committed reference run keeps


def record_files(run_dir: Path, name: str = RESULTS_FILE) -> RecordFiles:
    """Both forms of a run's record file ``name`` (plain and gzipped); a run writing anew removes both first."""
    plain = Path(run_dir) / name
    return RecordFiles(plain, plain.with_name(plain.name + COMPRESSED_SUFFIX))


def read_records(run_dir: Path, name: str = RESULTS_FILE) -> list[dict]:
    """Every record of the file ``name`` of the run in ``run_dir``: the plain file or, where that is absent,
    its ``.gz``."""
    found = [path for path in record_files(run_dir, name) if path.is_file()]
    if not found:
        raise DataError(
            f"{Path(run_dir) / name}: no such file (nor its {COMPRESSED_SUFFIX}): expected the "
            "per-case records of an active run"
        )
    path = found[0]
    opener = gzip.open if path.suffix == COMPRESSED_SUFFIX else open
    with opener(path, "rt", encoding="utf-8") as handle:
        return [json.loads(line) for line in handle if line.strip()]


def case_result(record: dict) -> CaseResult:
    """A record back as the :class:`CaseResult` it was written from (without the kept images)."""
    values = {k: v for k, v in record.items() if k not in ("moves", "correct")}
    values["steps"] = [StepRecord(**step) for step in values.get("steps", [])]
    return CaseResult(**values)


def read_results(run_dir: Path) -> dict[str, dict[str, list[CaseResult]]]:
    """The run's results as the report takes them: environment -> policy -> cases, in the order they ran."""
    results: dict[str, dict[str, list[CaseResult]]] = {}
    for record in read_records(run_dir):
        result = case_result(record)
        results.setdefault(result.env, {}).setdefault(result.policy, []).append(result)
    return results


def read_prescans(run_dir: Path) -> dict[str, dict[str, CasePrescan]]:
    """The run's pre-scans, environment -> case id -> pre-scan; ``{}`` for a run made before the pre-scan."""
    if not any(path.is_file() for path in record_files(run_dir, PRESCAN_FILE)):
        return {}
    out: dict[str, dict[str, CasePrescan]] = {}
    for record in read_records(run_dir, PRESCAN_FILE):
        scan = CasePrescan.from_dict(record)
        out.setdefault(scan.env, {})[scan.case_id] = scan
    return out
