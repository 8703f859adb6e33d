"""``task=active`` and ``task=active_survey``: dispatch only; the work is :mod:`pico_lab.active.experiment`."""

from __future__ import annotations

from omegaconf import DictConfig

from pico_lab.registry import register


@register("task", "active")
def active(cfg: DictConfig) -> dict:
    """Closed-loop evaluation of every policy on every environment's hard cases.

    The order of work and the outputs: :mod:`pico_lab.active.experiment`."""
    from pico_lab.active.experiment import run_active

    return run_active(cfg)


@register("task", "active_survey")
def active_survey(cfg: DictConfig) -> dict:
    """The lighting survey of the active cell (:mod:`pico_lab.active.survey`), from ground truth before any model."""
    from pico_lab.active.experiment import run_active_survey

    return run_active_survey(cfg)
