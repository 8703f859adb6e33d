"""With no ``ckpt``, the active run's detector and passive rows are finished jobs of ``active.detectors_from``.

The loop's detector is the job trained with the run's own config (everything but ``task`` and ``active``
equal); a passive row is the job of its model with the run's seed; a job without ``metrics.json`` or without a
checkpoint is not used, and a row with no job is noted, with paths relative to the project root.
"""

from __future__ import annotations

import json
from pathlib import Path

from omegaconf import OmegaConf

from pico_lab.active.experiment import passive_checkpoints, sweep_detector
from pico_lab.configs import compose_config


def _active(tmp_path: Path, *overrides: str):
    return compose_config(["+experiment=active", f"paths.output_dir={tmp_path / 'run'}",
                           f"paths.root_dir={tmp_path}", *overrides])


def _job(sweep: Path, name: str, config, overrides: list[str], finished: bool = True, ckpt: bool = True) -> Path:
    job = sweep / name
    (job / ".hydra").mkdir(parents=True)
    OmegaConf.save(config, job / ".hydra" / "config.yaml")
    OmegaConf.save(OmegaConf.create(overrides), job / ".hydra" / "overrides.yaml")
    if finished:
        (job / "metrics.json").write_text(json.dumps({"mean": {}, "per_class": {}}))
    if ckpt:
        (job / "checkpoints").mkdir()
        (job / "checkpoints" / "last.ckpt").write_bytes(b"x")
    return job


def _trained_with(cfg):
    """The config of the comparison job that trained ``cfg``'s detector: task=train, no active.* settings."""
    config = OmegaConf.to_container(cfg, resolve=False)
    config.pop("active")
    config["task"] = "train"
    return OmegaConf.create(config)


def test_detector_is_the_finished_job_of_the_same_config(tmp_path):
    sweep = tmp_path / "outputs" / "reference" / "baselines"
    cfg = _active(tmp_path, "seed=2")
    assert sweep_detector(cfg) is None  # no sweep yet: the run trains its own
    other = _trained_with(_active(tmp_path, "seed=1"))
    _job(sweep, "pico_seed1", other, ["model=pico", "seed=1"])
    _job(sweep, "pico_seed2_unfinished", _trained_with(cfg), ["model=pico", "seed=2"], finished=False)
    assert sweep_detector(cfg) is None  # another seed, and an unfinished job, are not this run's detector
    job = _job(sweep, "pico_seed2", _trained_with(cfg), ["model=pico", "seed=2"])
    assert sweep_detector(cfg) == job / "checkpoints" / "last.ckpt"
    assert sweep_detector(_active(tmp_path, "seed=2", "active.detectors_from=[]")) is None


def test_passive_rows_are_the_jobs_of_this_seed_and_missing_ones_are_noted(tmp_path):
    sweep = tmp_path / "outputs" / "reference" / "baselines"
    some = OmegaConf.create({"seed": 0, "task": "train"})
    dinomaly = _job(sweep, "dinomaly_seed0", some, ["model=dinomaly", "seed=0"])
    _job(sweep, "rdpp_seed0_no_ckpt", some, ["model=rdpp", "seed=0"], ckpt=False)
    _job(sweep, "msflow_seed1", OmegaConf.create({"seed": 1}), ["model=msflow", "seed=1"])
    paths, notes = passive_checkpoints(_active(tmp_path, "seed=0", "+active.passive_models.inpformer=given.ckpt"))
    assert paths == {"inpformer": "given.ckpt", "dinomaly": str(dinomaly / "checkpoints" / "last.ckpt")}
    missing = sorted(note.split(":")[0] for note in notes)
    assert missing == ["passive row msflow", "passive row patchcore", "passive row pico", "passive row rdpp"]
    assert all("(outputs/reference/baselines)" in note and str(tmp_path) not in note for note in notes)
    paths, notes = passive_checkpoints(_active(tmp_path, "active.passive_defaults=[]"))
    assert paths == {} and notes == []
