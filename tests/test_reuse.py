"""A sweep job whose config equals a finished job's is copied, not run (pico_lab/reuse.py)."""

from __future__ import annotations

import json

from omegaconf import OmegaConf

from pico_lab.reuse import RECORD, copy_results, find_reusable

IGNORE = ["experiment_name", "ablation_variant"]


def _job(root, name, config, finished=True):
    job = root / name
    (job / ".hydra").mkdir(parents=True)
    OmegaConf.save(OmegaConf.create(config), job / ".hydra" / "config.yaml")
    if finished:
        (job / "metrics.json").write_text(json.dumps({"mean": {"O-AUROC": 80.0}}))
    return job


def _config(**changes):
    config = {"experiment_name": "baselines", "seed": 0, "model": {"width": 8, "lr": "${optimizer.lr}"},
              "optimizer": {"lr": 5e-4}, "paths": {"output_dir": "/somewhere/a"}}
    config.update(changes)
    return config


def test_only_a_finished_job_with_an_equal_config_is_found(tmp_path):
    sweep = tmp_path / "baselines"
    _job(sweep, "unfinished", _config(), finished=False)
    _job(sweep, "other_seed", _config(seed=1))
    match = _job(sweep, "same", _config())
    wanted = OmegaConf.create(_config(experiment_name="ablation", ablation_variant="d_full",
                                      paths={"output_dir": "/elsewhere/b"}))
    assert find_reusable(wanted, [str(tmp_path / "missing"), str(sweep)], IGNORE) == match
    resuming = OmegaConf.create({**_config(), "resume": True})  # continuing a killed run computes the same
    assert find_reusable(resuming, [str(sweep)], IGNORE) == match
    assert find_reusable(wanted, [str(sweep)], []) is None, "labels count unless ignored"
    changed = OmegaConf.create(_config(model={"width": 16, "lr": "${optimizer.lr}"}))
    assert find_reusable(changed, [str(sweep)], IGNORE) is None
    resolved = OmegaConf.create(_config(model={"width": 8, "lr": 5e-4}))  # same value, not the same config
    assert find_reusable(resolved, [str(sweep)], IGNORE) is None


def test_results_are_copied_without_the_source_hydra_files_weights_or_predictions(tmp_path):
    source = _job(tmp_path, "source", _config())
    for name in ("checkpoints", "predictions", "logs"):
        (source / name).mkdir()
        (source / name / "x.bin").write_text(name)
    (source / "metrics_per_class.md").write_text("table")
    (source / "__main__.log").write_text("log")
    out = tmp_path / "job"
    (out / ".hydra").mkdir(parents=True)
    (out / ".hydra" / "config.yaml").write_text("own: config\n")
    copy_results(source, out)
    assert json.loads((out / "metrics.json").read_text())["mean"]["O-AUROC"] == 80.0
    assert (out / "metrics_per_class.md").read_text() == "table" and (out / "logs" / "x.bin").is_file()
    assert not (out / "checkpoints").exists() and not (out / "predictions").exists()
    assert not (out / "__main__.log").exists()
    assert (out / ".hydra" / "config.yaml").read_text() == "own: config\n"
    assert str(source) in (out / RECORD).read_text()


def test_a_committed_job_still_equals_its_command_line_under_todays_defaults():
    """The committed comparison job (bf16, recorded with ``data.verify: header``) equals what its command line
    composes today with ``precision=bf16``: how data are checked or loaded is not part of what a job computes, so
    a later default does not orphan the committed sweeps that ``reuse.from`` and ``resume`` read."""
    from pathlib import Path

    from pico_lab.configs import compose_config

    sweep = Path(__file__).resolve().parents[1] / "outputs" / "reference" / "baselines"
    job = sweep / "+experiment=baselines,model=pico,seed=0"
    cfg = compose_config(["+experiment=baselines", "model=pico", "seed=0", "precision=bf16",
                          "hydra.sweep.dir=" + str(sweep)])
    assert OmegaConf.load(job / ".hydra" / "config.yaml").data.verify == "header"
    assert cfg.data.verify == "full"
    assert find_reusable(cfg, [str(sweep)], IGNORE) == job


def test_a_job_recorded_under_a_moved_target_equals_todays(tmp_path):
    """The anomalib adapters moved to baselines/anomalib/: a job recorded with the old ``_target_`` is still the
    same job (pico_lab.safe_config.MOVED_TARGETS)."""
    old = {"seed": 0, "model": {"_target_": "pico_lab.bench.anomalib_patchcore.AnomalibPatchCore", "k": 9}}
    job = _job(tmp_path / "sweep", "old", old)
    new = {"seed": 0, "model": {"_target_": "baselines.anomalib.patchcore.AnomalibPatchCore", "k": 9}}
    assert find_reusable(OmegaConf.create(new), [str(tmp_path / "sweep")], []) == job
    other = {"seed": 0, "model": {"_target_": "baselines.patchcore.model.PatchCore", "k": 9}}
    assert find_reusable(OmegaConf.create(other), [str(tmp_path / "sweep")], []) is None
