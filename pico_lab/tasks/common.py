"""Helpers shared by tasks: building objects from the config, the run directory."""

from __future__ import annotations

import logging
from pathlib import Path

import lightning as L
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from pico_lab.models.module import AnomalyModule

log = logging.getLogger(__name__)


class ConfigError(ValueError):
    """A config value that cannot work; raised before a run writes anything."""


def output_dir(cfg: DictConfig) -> Path:
    return Path(cfg.paths.output_dir)


def build_module(cfg: DictConfig) -> AnomalyModule:
    model = instantiate(cfg.model, _convert_="all")
    optimizer = instantiate(cfg.optimizer)
    scheduler = instantiate(cfg.scheduler) if cfg.get("scheduler") else None
    config = OmegaConf.to_container(cfg, resolve=True)
    return AnomalyModule(model=model, optimizer=optimizer, scheduler=scheduler, config=config, **cfg.module)


def build_trainer(cfg: DictConfig) -> L.Trainer:
    callbacks = [instantiate(c) for c in (cfg.get("callbacks") or {}).values() if c is not None]
    loggers = [instantiate(c) for c in (cfg.get("logger") or {}).values() if c is not None]
    return instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)


def find_evaluator(trainer: L.Trainer):
    from pico_lab.evaluation.evaluator import Evaluator

    for callback in trainer.callbacks:
        if isinstance(callback, Evaluator):
            return callback
    return None
