"""The committed tree stays small enough to clone and copy, and its reference results stay readable.

Size limits: no tracked file over 1 MB, no tracked PNG over 300 KB (per-case records are committed gzipped,
figures only where a page shows them, downscaled). Readability: every committed reference run's overrides
compose with the current configs and every committed ``metrics.json`` parses.
"""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import pytest
from omegaconf import OmegaConf

REPO = Path(__file__).resolve().parents[1]
MAX_FILE_BYTES = 1_000_000
MAX_FIGURE_BYTES = 300_000
#: top-level keys that take a value, not a config option
VALUE_KEYS = {"seed", "resume", "ckpt", "experiment_name", "input", "category", "precision"}


def _tracked(*patterns: str) -> list[Path]:
    """Files git tracks that still exist in the working tree; skips outside a git checkout."""
    try:
        listed = subprocess.run(
            ["git", "ls-files", "-z", "--", *patterns], cwd=REPO, capture_output=True, check=True
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: the tracked files are unknown")
    return [REPO / name for name in listed.decode().split("\0") if name and (REPO / name).is_file()]


def _oversized(paths: list[Path], limit: int) -> list[str]:
    return sorted(f"{p.relative_to(REPO)} ({p.stat().st_size:,} bytes)" for p in paths if p.stat().st_size > limit)


def test_no_tracked_file_is_over_one_megabyte():
    too_big = _oversized(_tracked(), MAX_FILE_BYTES)
    assert not too_big, f"{len(too_big)} tracked file(s) over {MAX_FILE_BYTES:,} bytes: " + ", ".join(too_big[:5])


def test_no_tracked_figure_is_over_300_kilobytes():
    too_big = _oversized(_tracked("*.png"), MAX_FIGURE_BYTES)
    assert not too_big, f"{len(too_big)} PNG(s) over {MAX_FIGURE_BYTES:,} bytes: " + ", ".join(too_big[:5])


def _group_choices(overrides: list[str]) -> tuple[str, ...]:
    """The overrides that choose a config group option (``+experiment=x``, ``model=y``, ``backbone@model.backbone=z``:
    what a renamed or removed config breaks), not those that set a value (``seed=1``, ``+active.ckpt=...``)."""
    keys = {o: o.split("=", 1)[0].lstrip("+~") for o in overrides}
    return tuple(sorted(o for o, key in keys.items() if "@" in key or "." not in key and key not in VALUE_KEYS))


@pytest.mark.slow  # about 24 Hydra compositions
def test_every_committed_run_composes_with_the_current_configs():
    """One composition per distinct choice of config options among the committed runs (their full overrides):
    a renamed or removed experiment, ablation, model or task option fails here, naming the run."""
    from pico_lab.configs import compose_config

    configs = _tracked("outputs/reference/*.hydra/config.yaml")
    if not configs:
        pytest.skip("no committed reference run")
    runs: dict[tuple[str, ...], tuple[Path, list[str]]] = {}
    for config in configs:
        OmegaConf.load(config)  # the recorded config itself is readable YAML
        path = config.parent / "overrides.yaml"
        overrides = [str(o) for o in OmegaConf.load(path)] if path.is_file() else []
        runs.setdefault(_group_choices(overrides), (config.parent.parent, overrides))
    failed = []
    for run, overrides in runs.values():
        try:
            compose_config(overrides)
        except Exception as err:  # noqa: BLE001 - every failure is reported with its run
            failed.append(f"{run.relative_to(REPO)}: {type(err).__name__}: {str(err).splitlines()[0]}")
    assert not failed, "\n".join(failed)


def _finite(value) -> bool:
    if isinstance(value, float):
        return not math.isinf(value)  # NaN stands for "not defined" (e.g. AUROC of one class); inf never
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    if isinstance(value, list):
        return all(_finite(v) for v in value)
    return True


def test_every_committed_metrics_file_parses():
    files = _tracked("outputs/reference/*metrics.json")
    if not files:
        pytest.skip("no committed metrics.json")
    unreadable = []
    for path in files:
        try:
            metrics = json.loads(path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            unreadable.append(f"{path.relative_to(REPO)}: {err}")
            continue
        if not isinstance(metrics, dict) or not metrics or not _finite(metrics):
            unreadable.append(f"{path.relative_to(REPO)}: expected a non-empty object without infinities")
    assert not unreadable, "\n".join(unreadable[:5])


def _active_runs() -> list[Path]:
    """Committed active runs with per-case tables (the archived run's records predate the current format)."""
    return sorted(path.parent for path in (REPO / "outputs" / "reference" / "active").glob("*/active_kinds.md"))


def test_committed_case_tables_rebuild_from_the_gzipped_records(tmp_path):
    """``active_kinds.md`` and ``active_tests.md`` of each committed active run follow from its records alone,
    byte for byte: the gzipped records lost nothing the tables were made from."""
    from pico_lab.active.records import read_results
    from pico_lab.reports.active_report import write_case_tables

    runs = _active_runs()
    if not runs:
        pytest.skip("no committed active run")
    differ = []
    for run in runs:
        results = read_results(run)
        max_moves = len(next(iter(next(iter(results.values())).values()))[0].decisions) - 1
        out = tmp_path / run.name
        write_case_tables(out, results, max_moves)
        differ += [
            f"{run.name}/{n}"
            for n in ("active_kinds.md", "active_tests.md")
            if (out / n).read_bytes() != (run / n).read_bytes()
        ]
    assert not differ, f"rebuilt tables differ from the committed ones: {differ}"


def test_records_read_the_same_plain_or_gzipped_and_name_a_missing_file(tmp_path):
    import gzip

    from pico_lab.active.records import read_records, read_results
    from pico_lab.data.errors import DataError

    record = {
        "case_id": "c0",
        "env": "sim_arm",
        "policy": "passive",
        "category": "Cube",
        "label": 1,
        "reason": "occluded",
        "steps": [{"pose": {"angle_deg": 90.0}, "uncertainty": 0.1, "score": 0.2}],
        "decisions": [1],
        "decided_at": [0],
        "moves": 0,
        "correct": [1],
    }
    lines = json.dumps(record) + "\n" + json.dumps({**record, "case_id": "c1"}) + "\n"
    plain, packed = tmp_path / "plain", tmp_path / "packed"
    plain.mkdir(), packed.mkdir()
    (plain / "results.jsonl").write_text(lines)
    with gzip.open(packed / "results.jsonl.gz", "wt") as handle:
        handle.write(lines)
    assert read_records(plain) == read_records(packed) == [record, {**record, "case_id": "c1"}]
    ((case, _),) = [read_results(packed)["sim_arm"]["passive"]]
    assert case.steps[0].score == 0.2 and case.correct() == [1] and case.moves == 0
    with pytest.raises(DataError, match=r"results\.jsonl: no such file"):
        read_records(tmp_path)
