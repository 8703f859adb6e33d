"""PiCo-Lab: a plugin-based Lightning + Hydra framework for robust visual anomaly detection."""

import hashlib
import os
from pathlib import Path

from omegaconf import OmegaConf

from pico_lab.hardware import precision_option

__version__ = "0.1.0"

#: The project's Hydra config directory (``conf/`` beside the package in an editable install).
CONF_DIR = Path(__file__).resolve().parent.parent / "conf"


def home() -> Path:
    """Where ``data/`` (the rendered set) and ``outputs/`` live: ``$PICO_LAB_HOME``, else the checkout
    (the folder holding ``conf/``), whatever the working directory (``paths.root_dir`` overrides both)."""
    env = os.environ.get("PICO_LAB_HOME")
    return Path(env).expanduser().resolve() if env else CONF_DIR.parent


def plugin_config_dirs() -> list[str]:
    """``pkg://<package>.conf`` of every installed ``pico_lab.plugins`` entry point that ships a ``conf`` package:
    the config search path of external plugins (``hydra.searchpath`` in ``conf/config.yaml``), so their YAML
    composes without a command-line ``hydra.searchpath``."""
    import importlib.util
    from importlib.metadata import entry_points

    found = []
    for ep in entry_points(group="pico_lab.plugins"):
        package = ep.value.split(":")[0].split(".")[0]
        try:
            if importlib.util.find_spec(f"{package}.conf") is not None:
                found.append(f"pkg://{package}.conf")
        except (ImportError, ValueError):
            continue
    return found


#: The longest file name (bytes) Linux and macOS file systems take (NAME_MAX).
NAME_MAX = 255


def job_dirname(override_dirname: str, limit: int = NAME_MAX) -> str:
    """A sweep job's folder name: its overrides (``hydra.job.override_dirname``) as they are when they fit in
    ``limit`` bytes, else their first bytes + ``-`` + 10 hex digits of their SHA-1, so a grid with many overrides does
    not stop on ``File name too long``. The name is still one per override set (``resume=true`` finds the folder
    again); the job's ``.hydra/overrides.yaml`` keeps them all, and the sweep tables read that, not the name."""
    encoded = override_dirname.encode()
    if len(encoded) <= limit:
        return override_dirname
    digest = hashlib.sha1(encoded).hexdigest()[:10]
    head = encoded[: limit - len(digest) - 1].decode(errors="ignore")  # never split a UTF-8 character
    return f"{head}-{digest}"


OmegaConf.register_new_resolver("pico_lab_job_dirname", job_dirname, replace=True)
OmegaConf.register_new_resolver("pico_lab_home", lambda: str(home()), replace=True)
OmegaConf.register_new_resolver("pico_lab_plugin_configs", plugin_config_dirs, replace=True)
# precision=auto|fp32|bf16: the option of conf/precision/<part>/ composed (pico_lab/hardware.py)
OmegaConf.register_new_resolver("pico_lab_precision", precision_option, replace=True)
