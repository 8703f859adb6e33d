"""A flat, listable plugin registry (in the spirit of timm's ``register_model``).

One table per kind. Plugins register with a decorator::

    from pico_lab.registry import register

    @register("stage", "my_stage")
    class MyStage(torch.nn.Module): ...

Configs still instantiate through Hydra's ``_target_``; the registry is for listing
(``python -m pico_lab task=list``), validation (every plugin has a config, every config
targets a registered plugin) and discovery of third-party packages through the
``pico_lab.plugins`` entry-point group.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any, TypeVar

#: Kinds of plugin that are composed from a Hydra config group.
PLUGIN_KINDS: tuple[str, ...] = ("stage", "loss", "model", "backbone", "policy", "datamodule", "env")
#: Internal kinds: task dispatch and benchmark suites (no config group of their own).
INTERNAL_KINDS: tuple[str, ...] = ("task", "bench")
KINDS: tuple[str, ...] = PLUGIN_KINDS + INTERNAL_KINDS

#: Config groups whose options target plugins of each kind (``data/`` holds datamodules).
CONFIG_GROUPS: dict[str, tuple[str, ...]] = {
    "stage": ("stage/photometric", "stage/bottleneck", "stage/decoder"),
    "loss": ("loss",),
    "model": ("model",),
    "backbone": ("backbone",),
    "policy": ("policy",),
    "datamodule": ("data",),
    "env": ("env",),
}

#: Packages imported by :func:`discover` before entry points.
BUILTIN_PACKAGES: tuple[str, ...] = ("pico_lab", "plugins", "baselines")
ENTRY_POINT_GROUP = "pico_lab.plugins"

T = TypeVar("T")


class RegistryError(KeyError):
    """Unknown kind, unknown name or duplicate registration."""

    def __str__(self) -> str:  # KeyError quotes its message; we want it plain.
        return str(self.args[0])


@dataclass(frozen=True)
class Entry:
    kind: str
    name: str
    obj: Any

    @property
    def target(self) -> str:
        """The dotted path a config's ``_target_`` uses for this plugin."""
        return f"{self.obj.__module__}.{self.obj.__qualname__}"


_TABLES: dict[str, dict[str, Entry]] = {kind: {} for kind in KINDS}
_discovered = False


def _table(kind: str) -> dict[str, Entry]:
    if kind not in _TABLES:
        raise RegistryError(f"unknown plugin kind {kind!r}; known kinds: {', '.join(KINDS)}")
    return _TABLES[kind]


def register(kind: str, name: str) -> Callable[[T], T]:
    """Decorator that adds a class or function to the ``kind`` table under ``name``."""
    table = _table(kind)

    def decorator(obj: T) -> T:
        if name in table and table[name].obj is not obj:
            old = table[name].target
            raise RegistryError(
                f"duplicate {kind} plugin {name!r}: already registered by {old}; "
                f"pick another name (known {kind} plugins: {', '.join(sorted(table))})"
            )
        table[name] = Entry(kind, name, obj)
        return obj

    return decorator


def get(kind: str, name: str) -> Any:
    """Return the object registered as ``name``; the error lists the known names."""
    discover()
    table = _table(kind)
    if name not in table:
        raise RegistryError(
            f"unknown {kind} plugin {name!r}; known {kind} plugins: {', '.join(sorted(table)) or '(none)'}"
        )
    return table[name].obj


def entries(kind: str | None = None) -> list[Entry]:
    """All entries (of one kind, or of every kind), sorted by kind then name."""
    discover()
    kinds = KINDS if kind is None else (kind,)
    return [entry for k in kinds for _, entry in sorted(_table(k).items())]


def names(kind: str) -> list[str]:
    return [entry.name for entry in entries(kind)]


def find_target(target: str) -> Entry | None:
    """The entry whose dotted path is ``target`` (what a config's ``_target_`` names)."""
    for entry in entries():
        if entry.target == target:
            return entry
    return None


def _import_tree(package: str) -> None:
    try:
        module = importlib.import_module(package)
    except ModuleNotFoundError as err:
        if err.name == package:  # the package is simply not installed
            return
        raise
    for info in pkgutil.walk_packages(getattr(module, "__path__", []), prefix=f"{package}."):
        importlib.import_module(info.name)


def discover(force: bool = False) -> None:
    """Import built-in packages and every ``pico_lab.plugins`` entry point (once)."""
    global _discovered
    if _discovered and not force:
        return
    _discovered = True
    for package in BUILTIN_PACKAGES:
        _import_tree(package)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        loaded = ep.load()
        if hasattr(loaded, "__path__"):
            _import_tree(loaded.__name__)
