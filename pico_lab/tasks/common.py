"""Helpers shared by tasks: building objects from the config, the run directory."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import lightning as L
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from pico_lab.errors import ConfigError
from pico_lab.models.module import AnomalyModule

log = logging.getLogger(__name__)


#: Top-level keys every task reads, with the type they must have (constructor arguments are checked where
#: they are instantiated: pico_lab.errors.mistyped_argument).
TOP_LEVEL_TYPES = {"seed": int}


def check_top_level_types(cfg: DictConfig) -> None:
    """Raise a :class:`ConfigError` naming the key when a top-level value has the wrong type."""
    for key, kind in TOP_LEVEL_TYPES.items():
        value = cfg.get(key)
        if not isinstance(value, kind) or isinstance(value, bool):
            raise ConfigError(f"{key}={value!r} is a {type(value).__name__}; expected {kind.__name__}")


def output_dir(cfg: DictConfig) -> Path:
    return Path(cfg.paths.output_dir)


def build_module(cfg: DictConfig) -> AnomalyModule:
    model = instantiate(cfg.model, _convert_="all")
    optimizer = instantiate(cfg.optimizer)
    scheduler = instantiate(cfg.scheduler) if cfg.get("scheduler") else None
    config = OmegaConf.to_container(cfg, resolve=True)
    return AnomalyModule(model=model, optimizer=optimizer, scheduler=scheduler, config=config, **cfg.module)


def build_trainer(cfg: DictConfig, extra_callbacks: Sequence[L.Callback] = ()) -> L.Trainer:
    """The trainer of ``cfg.trainer`` with the callbacks of ``cfg.callbacks``, then ``extra_callbacks`` (a task's
    own, in this order), and the loggers of ``cfg.logger``."""
    callbacks = [instantiate(c) for c in (cfg.get("callbacks") or {}).values() if c is not None]
    loggers = [instantiate(c) for c in (cfg.get("logger") or {}).values() if c is not None]
    return instantiate(cfg.trainer, callbacks=[*callbacks, *extra_callbacks], logger=loggers or False)


def find_evaluator(trainer: L.Trainer):
    from pico_lab.evaluation.evaluator import Evaluator

    for callback in trainer.callbacks:
        if isinstance(callback, Evaluator):
            return callback
    return None
