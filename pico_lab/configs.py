"""Read the config repository (``conf/`` plus every ``hydra.searchpath`` entry) through Hydra.

Used by ``task=list`` and by the tests that check every registered plugin has a config and
every config targets a registered plugin.
"""

from __future__ import annotations

import copy
from collections import defaultdict
from collections.abc import Sequence
from functools import lru_cache

from hydra import compose, initialize_config_dir
from hydra._internal.config_repository import ConfigRepository
from hydra.core.global_hydra import GlobalHydra
from hydra.core.object_type import ObjectType
from omegaconf import OmegaConf

from pico_lab import CONF_DIR
from pico_lab.registry import CONFIG_GROUPS


def _loader():
    """Hydra's config loader, initialising Hydra on ``conf/`` if no app did."""
    instance = GlobalHydra.instance()
    if not instance.is_initialized():
        initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3")
    return instance.config_loader()


@lru_cache(maxsize=8)
def _repository(searchpath: tuple[str, ...] = ()) -> ConfigRepository:
    """The app's config repository plus extra ``hydra.searchpath`` entries (as a run sees them)."""
    search_path = copy.deepcopy(_loader().get_search_path())
    for entry in searchpath:
        search_path.append(provider="hydra.searchpath", path=entry)
    return ConfigRepository(config_search_path=search_path)


def group_options(group: str, searchpath: Sequence[str] = ()) -> list[str]:
    return sorted(_repository(tuple(searchpath)).get_group_options(group, results_filter=ObjectType.CONFIG))


def load_option(group: str, option: str, searchpath: Sequence[str] = ()) -> dict:
    """The raw YAML of one group option (defaults lists not expanded)."""
    config = _repository(tuple(searchpath)).load_config(config_path=f"{group}/{option}")
    if config is None:
        raise FileNotFoundError(f"no config {group}/{option}.yaml in the search path")
    return OmegaConf.to_container(config.config, resolve=False) or {}


def config_targets(searchpath: Sequence[str] = ()) -> dict[str, list[str]]:
    """Map each ``_target_`` named by a plugin config group option to ``group/option.yaml`` files."""
    targets: dict[str, list[str]] = defaultdict(list)
    for groups in CONFIG_GROUPS.values():
        for group in groups:
            for option in group_options(group, searchpath):
                target = load_option(group, option, searchpath).get("_target_")
                if target:
                    targets[target].append(f"{group}/{option}.yaml")
    return dict(targets)


def compose_config(overrides: list[str] | None = None, config_name: str = "config"):
    """Compose the primary config like the command line does (for tests and notebooks)."""
    _loader()
    return compose(config_name=config_name, overrides=overrides or [], return_hydra_config=True)
