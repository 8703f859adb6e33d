"""``task=train`` (fit, then test the last weights) and ``task=test`` (a checkpoint)."""

from __future__ import annotations

import csv
import json
import logging
from pathlib import Path

import lightning as L
from hydra.utils import instantiate
from lightning.pytorch.loggers import CSVLogger
from omegaconf import DictConfig

from pico_lab.memory import release_training_state
from pico_lab.models.checkpoint_io import checkpoint_write
from pico_lab.models.loading import read_checkpoint
from pico_lab.phase_estimate import PhaseEstimate, comparison_line
from pico_lab.provenance import PhaseClock, children_peak_mib, collect
from pico_lab.registry import register
from pico_lab.sim.dataset import render_processes
from pico_lab.tasks.common import ConfigError, build_module, build_trainer, find_evaluator, output_dir

log = logging.getLogger(__name__)


def _finish(cfg: DictConfig, trainer: L.Trainer, clock: PhaseClock, validation: dict | None = None,
            estimate: PhaseEstimate | None = None) -> dict:
    """``metrics.json``: the evaluator's test metrics, plus ``validation`` (the validation loss and threshold,
    the only numbers configurations are chosen on) and ``provenance`` (what made them: :mod:`pico_lab.provenance`)."""
    evaluator = find_evaluator(trainer)
    metrics = evaluator.metrics if evaluator else {}
    out = output_dir(cfg)
    if not evaluator:  # still leave a metrics.json: the callback-metrics of the test loop
        metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
    estimated = estimate.seconds if estimate is not None else None
    if estimated:
        log.info("%s", comparison_line(estimated, clock.seconds))
    provenance = collect(cfg, trainer, clock, estimated)
    added = {**({"validation": validation} if validation else {}), "provenance": provenance}
    metrics = {**metrics, **added}
    meta = out / "predictions" / "meta.json"
    if meta.is_file():  # with the predictions too, so task=report rebuilds metrics.json with them
        meta.write_text(json.dumps({**json.loads(meta.read_text()), **added}, indent=2))
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    log.info("outputs written to %s", out)
    return metrics


def prepare_data(datamodule: L.LightningDataModule, clock: PhaseClock) -> None:
    """Render a data set made on first use (``creates_root``, no ``manifest.json`` yet) before the fit, timed as
    the ``render`` phase (Lightning's own ``prepare_data`` then finds it made); its estimate comes from its first
    rendered objects. Called where Lightning would call it: after the model is built."""
    root = getattr(datamodule, "root", None)
    if not getattr(datamodule, "creates_root", False) or root is None or (Path(root) / "manifest.json").is_file():
        return
    log.info("the data set %s is rendered first; its progress lines give the ETA from the first objects", root)
    clock.start("render")
    datamodule.prepare_data()
    clock.stop("render")
    if render_processes(getattr(datamodule, "render_processes", 1)) > 1:  # its workers are the only children so far
        clock.render_workers_mib = children_peak_mib()


def _estimator(cfg: DictConfig, clock: PhaseClock) -> PhaseEstimate | None:
    enabled = cfg.get("estimate", "auto")
    if not (isinstance(enabled, bool) or enabled == "auto"):
        raise ConfigError(f"estimate={enabled!r}; expected auto, true or false")
    return PhaseEstimate(clock, always=enabled is True) if enabled else None


def unfinished_run_checkpoint(cfg: DictConfig) -> Path | None:
    """``last.ckpt`` of this run's own folder when it has one and no ``metrics.json``.

    A run continues only in its own folder, and only a run of its config: ``resume=true`` chose the folder before
    Hydra made one (:func:`pico_lab.runs.resume_arguments`: the newest unfinished run whose config equals this one,
    or ``resume=DIR``), a sweep job's folder is named by its overrides, and ``main`` refused a folder whose
    unfinished run has another config (:func:`pico_lab.runs.check_unchanged`)."""
    here = output_dir(cfg)
    ckpt = here / "checkpoints" / "last.ckpt"
    return ckpt if ckpt.is_file() and not (here / "metrics.json").exists() else None


@register("task", "train")
def train(cfg: DictConfig) -> dict:
    """Fit the model on the datamodule's train split, then test it.

    ``resume=true`` (or ``resume=DIR``) continues a killed run in its own folder from its last checkpoint
    (:func:`unfinished_run_checkpoint`): weights, optimiser, loop position, data-loader position and RNG states
    are restored, so the result equals an uninterrupted run.
    """
    clock = PhaseClock()
    estimate = _estimator(cfg, clock)
    ckpt = cfg.get("ckpt")
    if cfg.get("resume") and not ckpt:
        ckpt = unfinished_run_checkpoint(cfg)
        if ckpt is None:
            log.info("resume: no unfinished run of %s with this config; starting afresh in %s", cfg.experiment_name,
                     output_dir(cfg))
        else:
            log.info("resume=true: continuing from %s", ckpt)
    resumed_step = int(read_checkpoint(ckpt).get("global_step", 0)) if ckpt else 0  # a damaged file: one clear error
    L.seed_everything(cfg.seed, workers=True)
    datamodule = instantiate(cfg.data, _convert_="all")
    module = build_module(cfg)
    trainer = build_trainer(cfg, [clock, *([estimate] if estimate else [])])  # the estimate after the clock
    if resumed_step:
        keep_logged_rows_before(trainer, resumed_step)
    prepare_data(datamodule, clock)
    trainer.fit(module, datamodule=datamodule, ckpt_path=str(ckpt) if ckpt else None, weights_only=True)
    # Fix the image threshold on the validation split (normal train objects only), then save the
    # final weights with it, so task=test / predict / active reuse exactly this threshold.
    results = trainer.validate(module, datamodule=datamodule, verbose=False)
    last = output_dir(cfg) / "checkpoints" / "last.ckpt"
    with checkpoint_write(last):  # disk full: one line naming the file and the free space, with any trainer.plugins
        trainer.save_checkpoint(last, weights_only=False)  # full: resumable
    release_training_state(trainer, module)
    trainer.test(module, datamodule=datamodule)
    return _finish(cfg, trainer, clock, validation_summary(results, module), estimate)


def keep_logged_rows_before(trainer: L.Trainer, step: int) -> None:
    """Keep the rows (``step`` < the resumed step) of each CSV log this run writes to that already exists: a
    sweep job resumed in its own folder, so its curve runs from step 0 however often it was stopped.

    Lightning's ``CSVLogger`` deletes an existing ``metrics.csv`` when its writer is created; this creates the
    writer first, writes the kept rows back and tells the writer their header, so it appends after them.
    """
    for logger in trainer.loggers:
        if not isinstance(logger, CSVLogger) or not (path := Path(logger.log_dir) / "metrics.csv").is_file():
            continue
        with path.open(newline="") as file:
            kept = [row for row in csv.DictReader(file) if row.get("step") and int(row["step"]) < step]
        writer = logger.experiment  # deletes the file
        if not kept:
            continue
        columns = sorted(set().union(*kept))
        with path.open("w", newline="") as file:
            out = csv.DictWriter(file, fieldnames=columns, restval="")
            out.writeheader()
            out.writerows(kept)
        writer.metrics_keys = columns


def validation_summary(results: list[dict] | None, module) -> dict:
    """``{"loss": val/loss or None, "image_threshold": ...}`` of a finished ``trainer.validate``."""
    loss = (results or [{}])[0].get("val/loss")
    threshold = float(module.image_threshold)
    return {"loss": None if loss is None else float(loss),
            "image_threshold": threshold if threshold == threshold else None}


@register("task", "test")
def test(cfg: DictConfig) -> dict:
    """Test the weights in ``ckpt=PATH`` on the datamodule's test split."""
    if not cfg.get("ckpt"):
        raise ConfigError("task=test needs ckpt=PATH (a checkpoint written by task=train)")
    read_checkpoint(cfg.ckpt)  # a damaged file is one clear error before anything heavy is built
    clock = PhaseClock()
    L.seed_everything(cfg.seed, workers=True)
    datamodule = instantiate(cfg.data, _convert_="all")
    module = build_module(cfg)
    trainer = build_trainer(cfg, [clock])
    prepare_data(datamodule, clock)
    trainer.test(module, datamodule=datamodule, ckpt_path=cfg.ckpt, weights_only=True)
    return _finish(cfg, trainer, clock)
