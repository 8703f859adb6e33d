"""``task=list``: every registered plugin, by kind, with the config files that target it."""

from __future__ import annotations

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from pico_lab import registry
from pico_lab.configs import config_targets


@registry.register("task", "list")
def list_plugins(cfg: DictConfig | None = None) -> list[tuple[str, str, str]]:
    """Print and return (kind, name, config files) rows for every plugin kind."""
    searchpath = list(HydraConfig.get().searchpath) if HydraConfig.initialized() else []
    targets = config_targets(searchpath)
    rows = []
    for entry in registry.entries():
        if entry.kind in registry.INTERNAL_KINDS:
            files = "-"
        else:
            files = ", ".join(sorted(targets.get(entry.target, []))) or "(no config)"
        rows.append((entry.kind, entry.name, files))
    width_kind = max(len(r[0]) for r in rows)
    width_name = max(len(r[1]) for r in rows)
    print(f"{'kind':<{width_kind}}  {'name':<{width_name}}  config")
    for kind, name, files in rows:
        print(f"{kind:<{width_kind}}  {name:<{width_name}}  {files}")
    return rows


list_plugins.writes_outputs = False  # a listing leaves no run dir behind
