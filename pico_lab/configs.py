"""Read the config repository (``conf/``, every installed plugin's ``conf/`` and any other ``hydra.searchpath``
entry) through Hydra, and check a composed config before torch is imported.

Used by ``task=list``, ``--help``, the did-you-mean hints, the checks ``cli`` runs as soon as the command line
composes (a refused value is answered in about a second, before the ~7 s of torch and Lightning imports), and by the
tests that check every registered plugin has a config and every config targets a registered plugin.
"""

from __future__ import annotations

import copy
from collections import defaultdict
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path

from hydra import compose, initialize_config_dir
from hydra._internal.config_repository import ConfigRepository
from hydra.core.global_hydra import GlobalHydra
from hydra.core.object_type import ObjectType
from omegaconf import DictConfig, OmegaConf

from pico_lab import CONF_DIR, plugin_config_dirs
from pico_lab.data.errors import DataError
from pico_lab.errors import CheckpointError, ConfigError
from pico_lab.registry import CONFIG_GROUPS


def _loader():
    """Hydra's config loader, initialising Hydra on ``conf/`` if no app did."""
    instance = GlobalHydra.instance()
    if not instance.is_initialized():
        initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3")
    return instance.config_loader()


@lru_cache(maxsize=8)
def _cached_repository(searchpath: tuple[str, ...]) -> ConfigRepository:
    search_path = copy.deepcopy(_loader().get_search_path())
    for entry in searchpath:
        search_path.append(provider="hydra.searchpath", path=entry)
    return ConfigRepository(config_search_path=search_path)


def _repository(searchpath: Sequence[str] = ()) -> ConfigRepository:
    """The app's config repository as a run sees it: ``conf/``, the ``conf/`` of every installed plugin (the
    ``hydra.searchpath`` of ``conf/config.yaml``) and the extra ``searchpath`` entries."""
    return _cached_repository(tuple(dict.fromkeys([*_plugin_dirs(), *searchpath])))


@lru_cache(maxsize=1)
def _plugin_dirs() -> tuple[str, ...]:
    return tuple(plugin_config_dirs())  # entry points are read once: a listing asks for every group's options


def group_options(group: str, searchpath: Sequence[str] = ()) -> list[str]:
    """The options of a config group, installed plugins' included (``stage/photometric`` -> ``[..., gamma]``)."""
    return sorted(_repository(searchpath).get_group_options(group, results_filter=ObjectType.CONFIG))


def config_groups(searchpath: Sequence[str] = ()) -> dict[str, list[str]]:
    """Every config group with its options (``{"data": [...], "stage/photometric": [...]}``), installed plugins'
    included; Hydra's own ``hydra/`` groups left out."""
    repository, groups = _repository(searchpath), {}

    def walk(parent: str) -> None:
        for name in sorted(repository.get_group_options(parent, results_filter=ObjectType.GROUP)):
            group = f"{parent}/{name}" if parent else name
            if group == "hydra":
                continue
            options = repository.get_group_options(group, results_filter=ObjectType.CONFIG)
            if options:
                groups[group] = sorted(options)
            walk(group)

    walk("")
    return groups


def load_option(group: str, option: str, searchpath: Sequence[str] = ()) -> dict:
    """The raw YAML of one group option (defaults lists not expanded)."""
    config = _repository(searchpath).load_config(config_path=f"{group}/{option}")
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


#: The folder under ``outputs/`` of a single run, by task (``hydra.run.dir``, conf/hydra/default.yaml): predictions
#: and exported models are not runs of an experiment; every other task writes to ``runs/<experiment_name>``.
TASK_FOLDERS = {"predict": "predict", "export": "export"}


def run_folder(task: str, experiment_name: str) -> str:
    """``predict`` / ``export`` for those tasks, else ``runs/<experiment_name>`` (:data:`TASK_FOLDERS`)."""
    return TASK_FOLDERS.get(str(task), f"runs/{experiment_name}")


OmegaConf.register_new_resolver("pico_lab_run_folder", run_folder, replace=True)


#: Keys whose type is checked as soon as the command line composes, before torch is imported (a wrong one is
#: answered in about a second); the arguments of every object are checked again when it is built
#: (:func:`pico_lab.errors.mistyped_argument`). Keys a config leaves out are not checked.
CHECKED_TYPES: dict[str, tuple[type, ...]] = {
    "seed": (int,),
    "trainer.max_steps": (int,),
    "trainer.max_epochs": (int, type(None)),
    "data.batch_size": (int,),
    "data.image_size": (int, list),
}

#: Data modules that read a root that must exist (the others make theirs: PiCo-Sim renders it), with the layout
#: they expect; checked as soon as the command line composes, and again by the module when it is built.
EXISTING_ROOTS: dict[str, str] = {
    "pico_lab.data.m2ad.M2ADDataModule": "an M2AD-layout root <root>/<Class>/{Good,NG,GT}/<object>/A000_I01.png",
    "pico_lab.data.folder.FolderDataModule": "an MVTec-style root <root>/<category>/train/good/*.png",
}

_MISSING = object()


def _type_names(kinds: tuple[type, ...]) -> str:
    return " or ".join("null" if kind is type(None) else kind.__name__ for kind in kinds)


def check_types(cfg: DictConfig) -> None:
    """A :class:`ConfigError` naming the key when a value of :data:`CHECKED_TYPES` has another type."""
    for key, kinds in CHECKED_TYPES.items():
        value = OmegaConf.select(cfg, key, default=_MISSING)
        if value is _MISSING:
            continue
        if OmegaConf.is_config(value):
            value = OmegaConf.to_container(value, resolve=True)
        if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):
            raise ConfigError(f"{key}={value!r} is a {type(value).__name__}; expected {_type_names(kinds)}")


def check_paths(cfg: DictConfig) -> None:
    """The files a command line names that must exist: ``ckpt``, ``input`` of ``task=predict``, the data root of
    the modules of :data:`EXISTING_ROOTS`. The messages are those of the code that reads them."""
    ckpt = cfg.get("ckpt")
    if ckpt and not Path(str(ckpt)).is_file():
        where = " (a directory)" if Path(str(ckpt)).is_dir() else ""
        raise CheckpointError(f"checkpoint {ckpt} does not exist{where}")
    source = cfg.get("input")
    if cfg.get("task") == "predict" and source and not Path(str(source)).exists():
        raise ConfigError(f"input={source}: no such file or folder")
    data = cfg.get("data")
    layout = EXISTING_ROOTS.get(str(data.get("_target_"))) if OmegaConf.is_dict(data) else None
    if layout and not Path(str(data.root)).is_dir():
        raise DataError(f"data.root={data.root}: no such directory; expected {layout}")


def check_composed(cfg: DictConfig) -> None:
    """What can be checked of a composed config without torch (:func:`check_types`, :func:`check_paths`)."""
    check_types(cfg)
    check_paths(cfg)
