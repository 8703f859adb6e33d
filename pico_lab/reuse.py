"""Reuse a finished sweep job whose config equals this one's instead of running it again.

Two grids can hold the same job: the ablation's (d) is the comparison's PiCo job (Table 2 (d) = Table 1's PiCo, same
seed and budget). ``reuse.from`` lists sweep dirs to look in; a finished job there (one with ``metrics.json``) whose
stored config (``.hydra/config.yaml``, unresolved) equals this job's — after dropping ``hydra``, ``paths`` (where
files go, not what is computed), ``reuse`` itself, ``resume`` and the label keys of ``reuse.ignore``, a key added
since at its default read as absent (:data:`ADDED_WITH_DEFAULT`), a moved ``_target_`` read as its new name
(:data:`pico_lab.safe_config.MOVED_TARGETS`) — has its results copied into this job's dir, which
also gets ``reused_from.txt`` naming the source. Its own ``.hydra/`` stays, so the tables read this grid's labels.
Only the config is compared, not the code's commit: reuse across code versions is the caller's choice, made by
listing the dir.

The active evaluation reuses checkpoints the same way (``active.detectors_from``): its loop's detector is the
finished job whose config equals the run's training config (:func:`find_reusable`, then :func:`job_checkpoint`),
its passive rows the jobs of other models with the same seed (:func:`sweep_checkpoints`).
"""

from __future__ import annotations

import copy
import shutil
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from pico_lab.safe_config import moved_targets

#: Always dropped before comparing: Hydra's own node, file locations, this feature's settings, ``resume`` (a
#: resumed run ends with the same weights and metrics as an uninterrupted one), the settings of ``task=bench`` and
#: the phase estimate (timed on a copy of the model, it changes nothing a run computes).
NOT_COMPARED = ("hydra", "paths", "reuse", "resume", "bench", "estimate")
#: Nested keys dropped too: how data are checked, loaded and rendered, not which data or what is computed (a job
#: recorded with an earlier default, e.g. ``data.verify: header`` or ``data.render_processes: 2``, still equals
#: today's; the rendered bytes do not depend on the number of render processes, so a sweep resumed on a machine
#: with more cores is the same run).
NOT_COMPARED_NESTED = (
    ("data", "verify"), ("data", "num_workers"), ("data", "pin_memory"), ("data", "render_processes"),
)
#: Keys added after jobs were recorded, with the value that computes what those jobs computed: a config holding that
#: value equals one recorded before the key existed (any other value is compared as usual).
ADDED_WITH_DEFAULT = (
    (("data", "train_illuminations"), None), (("data", "heldout_illuminations"), None),
    # a report of a run with an illumination split (pico_lab/reports/map_regions.py), as conf/callbacks/default.yaml
    (("callbacks", "map_regions"), {"_target_": "pico_lab.reports.map_regions.MapRegions", "dark_luma": 20,
                                    "saturated_luma": 250, "chunk": 64}),
)
#: Never copied from the source job: the source's own Hydra files and its bulky outputs.
NOT_COPIED = (".hydra", "checkpoints", "predictions", "error.txt", "reused_from.txt")
RECORD = "reused_from.txt"


def comparable(config: dict, ignore: list[str] | tuple[str, ...] = ()) -> dict:
    """``config`` without the keys that do not change what a job computes, moved targets under their new names."""
    kept = moved_targets(copy.deepcopy({k: v for k, v in config.items() if k not in NOT_COMPARED and k not in ignore}))
    for group, key in NOT_COMPARED_NESTED:
        if isinstance(kept.get(group), dict) and key in kept[group]:
            kept[group] = {k: v for k, v in kept[group].items() if k != key}
    for (group, key), default in ADDED_WITH_DEFAULT:
        if isinstance(kept.get(group), dict) and key in kept[group] and kept[group][key] == default:
            kept[group] = {k: v for k, v in kept[group].items() if k != key}
    return kept


def find_reusable(cfg: DictConfig, sources: list[str], ignore: list[str]) -> Path | None:
    """The first finished job under ``sources`` whose config equals ``cfg`` (see the module docstring)."""
    wanted = comparable(OmegaConf.to_container(cfg, resolve=False), ignore)
    for source in sources:
        root = Path(source)
        if not root.is_dir():
            continue
        for job in sorted(p for p in root.iterdir() if (p / "metrics.json").is_file()):
            stored = job / ".hydra" / "config.yaml"
            if stored.is_file() and comparable(OmegaConf.to_container(OmegaConf.load(stored), resolve=False),
                                               ignore) == wanted:
                return job
    return None


def copy_results(source: Path, out: Path) -> None:
    """Copy ``source``'s results (not its ``.hydra/``, checkpoints or predictions) into ``out``; record it."""
    out.mkdir(parents=True, exist_ok=True)
    for path in source.iterdir():
        if path.name in NOT_COPIED or path.suffix == ".log":
            continue
        if path.is_dir():
            shutil.copytree(path, out / path.name, dirs_exist_ok=True)
        else:
            shutil.copy2(path, out / path.name)
    (out / RECORD).write_text(
        f"{source}\nThis job was not run: the finished job above has the same config (reuse.from; "
        "labels ignored: see .hydra/config.yaml reuse.ignore), and its results were copied here.\n"
    )


def job_checkpoint(job: Path | None) -> Path | None:
    """``job``'s ``checkpoints/last.ckpt`` when the job finished (``metrics.json``) and kept its checkpoint."""
    if job is None:
        return None
    ckpt = job / "checkpoints" / "last.ckpt"
    return ckpt if ckpt.is_file() and (job / "metrics.json").is_file() else None


def sweep_checkpoints(sources: list[str]) -> dict[tuple, Path]:
    """(``model`` choice, seed) -> the checkpoint of the first finished job under ``sources`` that kept one."""
    from pico_lab.reports.sweep import read_sweep

    found: dict[tuple, Path] = {}
    for source in sources:
        if Path(source).is_dir():
            for record in read_sweep(Path(source)):
                ckpt = job_checkpoint(record.directory)
                if ckpt is not None:
                    found.setdefault((record.choice("model"), record.value("seed")), ckpt)
    return found
