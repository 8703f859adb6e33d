"""PiCo-Lab: a plugin-based Lightning + Hydra framework for robust visual anomaly detection."""

import os
from pathlib import Path

from omegaconf import OmegaConf

__version__ = "0.1.0"

#: The project's Hydra config directory (``conf/`` beside the package in an editable install).
CONF_DIR = Path(__file__).resolve().parent.parent / "conf"


def home() -> Path:
    """Where ``data/`` (the rendered set) and ``outputs/`` live: ``$PICO_LAB_HOME``, else the checkout
    (the folder holding ``conf/``), whatever the working directory (``paths.root_dir`` overrides both)."""
    env = os.environ.get("PICO_LAB_HOME")
    return Path(env).expanduser().resolve() if env else CONF_DIR.parent


OmegaConf.register_new_resolver("pico_lab_home", lambda: str(home()), replace=True)
