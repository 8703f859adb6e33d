"""PiCo-Lab: a plugin-based Lightning + Hydra framework for robust visual anomaly detection."""

from pathlib import Path

__version__ = "0.1.0"

#: The project's Hydra config directory (``conf/`` beside the package in an editable install).
CONF_DIR = Path(__file__).resolve().parent.parent / "conf"
