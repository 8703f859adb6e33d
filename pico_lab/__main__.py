"""``python -m pico_lab [task=NAME] [overrides]``: compose the config and dispatch the task."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

from pico_lab import CONF_DIR, registry
from pico_lab.tasks.common import ConfigError


def _remove_unstarted_run(cfg: DictConfig) -> None:
    """Delete the run dir Hydra made if it holds nothing but Hydra's own files."""
    out = Path(cfg.paths.output_dir)
    if out.is_dir() and all(p.name == ".hydra" or p.suffix == ".log" for p in out.iterdir()):
        shutil.rmtree(out)


@hydra.main(config_path=str(CONF_DIR), config_name="config", version_base="1.3")
def main(cfg: DictConfig):
    try:
        task = registry.get("task", cfg.task)
    except registry.RegistryError as err:
        _remove_unstarted_run(cfg)
        sys.exit(f"error: task={cfg.task}: {err}")
    try:
        result = task(cfg)
    except (ConfigError, registry.RegistryError) as err:
        _remove_unstarted_run(cfg)
        sys.exit(f"error: {err}")
    if not getattr(task, "writes_outputs", True):
        _remove_unstarted_run(cfg)
    return result


if __name__ == "__main__":
    main()
