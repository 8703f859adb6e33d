"""Helpers shared by tasks: building objects from the config, the run directory."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import lightning as L
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from pico_lab.errors import ConfigError  # noqa: F401 - the tasks import it from here
from pico_lab.models.module import AnomalyModule
from pico_lab.reports.run_figures import with_run_figures

log = logging.getLogger(__name__)


def output_dir(cfg: DictConfig) -> Path:
    return Path(cfg.paths.output_dir)


def build_module(cfg: DictConfig) -> AnomalyModule:
    model = instantiate(cfg.model, _convert_="all")
    optimizer = instantiate(cfg.optimizer)
    scheduler = instantiate(cfg.scheduler) if cfg.get("scheduler") else None
    config = OmegaConf.to_container(cfg, resolve=True)
    return AnomalyModule(model=model, optimizer=optimizer, scheduler=scheduler, config=config, **cfg.module)


def build_trainer(cfg: DictConfig, extra_callbacks: Sequence[L.Callback] = ()) -> L.Trainer:
    """The trainer of ``cfg.trainer`` with the callbacks of ``cfg.callbacks`` (each evaluator followed by the
    :class:`~pico_lab.reports.run_figures.RunFigures` that draws its figures), then ``extra_callbacks`` (a task's
    own, in this order), and the loggers of ``cfg.logger``."""
    callbacks = with_run_figures([instantiate(c) for c in (cfg.get("callbacks") or {}).values() if c is not None])
    loggers = [instantiate(c) for c in (cfg.get("logger") or {}).values() if c is not None]
    return instantiate(cfg.trainer, callbacks=[*callbacks, *extra_callbacks], logger=loggers or False)


def find_evaluator(trainer: L.Trainer):
    from pico_lab.evaluation.evaluator import Evaluator

    for callback in trainer.callbacks:
        if isinstance(callback, Evaluator):
            return callback
    return None
