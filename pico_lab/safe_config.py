"""A config read from a file is data, never code: the one gate a stored config passes before it is built.

Checkpoint hyper-parameters and a sweep's ``multirun.yaml`` were written by whoever wrote the file, not
by the user's command line, yet Hydra's ``instantiate`` calls whatever a config names. Checking the
``_target_`` strings by prefix is not enough, for two reasons, and the gate closes both:

- an interpolation (``${oc.create:{_target_: ...}}``) is resolved inside ``instantiate``, after any check
  of the strings. A stored config is written resolved (``task=train`` saves ``to_container(resolve=True)``),
  so a string that still holds ``${`` is refused and nothing is resolved;
- a dotted name walks attributes (``torch.nn.functional.torch.load`` IS ``torch.load``). So every
  ``_target_`` is looked up, and the object it names must be a registered plugin or one of
  :data:`ALLOWED_TARGETS`. Identity decides, not the spelling.

Callers instantiate the plain container :func:`stored_config` returns, never the file's own node.
"""

from __future__ import annotations

import copy
import sys
from collections.abc import Iterator
from types import ModuleType
from typing import Any

from hydra._internal.utils import _locate  # as get_object, without its error log line
from omegaconf import OmegaConf

from pico_lab import registry
from pico_lab.errors import CheckpointError

#: Objects a stored config may build that are not plugins: what ``conf/`` and the committed runs use as
#: optimisers (``optimizer``), schedules (``scheduler``) and sweep tables (``hydra.callbacks``).
ALLOWED_TARGETS: tuple[str, ...] = (
    "torch.optim.Adam",
    "torch.optim.AdamW",
    "baselines.rdpp.optim.grouped_adam",
    "anomalib.models.image.dinomaly.components.optimizer.StableAdamW",  # optional: only when anomalib is installed
    "pico_lab.models.schedules.warm_cosine",
    "pico_lab.models.schedules.warmup_stable_decay",
    "baselines.msflow.schedule.warmup_multistep",
    "baselines.anomalib.dinomaly.anomalib_warm_cosine",
    "pico_lab.reports.sweep_table.SweepTable",
    "pico_lab.reports.comparison_table.ComparisonTable",
    "pico_lab.reports.light_shift_figure.LightShiftFigure",
)
#: Plugins and schedules that moved after committed runs recorded them: the old dotted name -> the new one. A stored
#: ``_target_`` that names an old path is rewritten to the new one before the check, so those runs still load and
#: build the moved object (the anomalib adapters left ``pico_lab/bench/`` for ``baselines/anomalib/``; the active
#: environments left ``pico_lab/active/`` for ``plugins/envs/``, beside the policies).
MOVED_TARGETS: dict[str, str] = {
    "pico_lab.bench.anomalib_dinomaly.AnomalibDinomaly": "baselines.anomalib.dinomaly.AnomalibDinomaly",
    "pico_lab.bench.anomalib_dinomaly.anomalib_warm_cosine": "baselines.anomalib.dinomaly.anomalib_warm_cosine",
    "pico_lab.bench.anomalib_patchcore.AnomalibPatchCore": "baselines.anomalib.patchcore.AnomalibPatchCore",
    "pico_lab.active.sim_arm.SimArmEnv": "plugins.envs.sim_arm.SimArmEnv",
    "pico_lab.active.replay.ReplayEnv": "plugins.envs.replay.ReplayEnv",
}


def _walk(node: Any, key: str) -> Iterator[tuple[str, Any]]:
    """``(dotted key, node)`` for ``node`` and everything under it (dict keys and list items)."""
    yield key, node
    if isinstance(node, dict):
        for name, value in node.items():
            yield from _walk(value, f"{key}.{name}" if key else str(name))
    elif isinstance(node, list):
        for index, value in enumerate(node):
            yield from _walk(value, f"{key}[{index}]")


def _strings(node: Any, key: str) -> Iterator[tuple[str, str]]:
    """``(dotted key, text)`` for every string value and dict key under ``node``."""
    for path, value in _walk(node, key):
        if isinstance(value, str):
            yield path, value
        elif isinstance(value, dict):
            yield from ((path, name) for name in value if isinstance(name, str))


def refuse_interpolations(node: Any, where: str, key: str = "", error: type[ValueError] = CheckpointError) -> None:
    """Raise ``error`` for the first string under ``node`` that holds ``${``."""
    for path, text in _strings(node, key):
        if "${" in text:
            shown = text if len(text) <= 160 else text[:160] + "…"
            raise error(f"{where}: refuses {path or 'the config'} = {shown!r}: a stored config is written "
                        "resolved, and an interpolation in it could build any object")


def _allowed_objects() -> tuple[list[Any], set[str]]:
    """The registered plugins (not tasks or benchmark suites) and the :data:`ALLOWED_TARGETS` objects,
    and the allowed names whose optional package (anomalib) is not installed."""
    objects, missing = [entry.obj for kind in registry.PLUGIN_KINDS for entry in registry.entries(kind)], set()
    for name in ALLOWED_TARGETS:
        try:
            objects.append(_locate(name))
        except ImportError:
            missing.add(name)
    return objects, missing


def _name(obj: Any) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', type(obj).__name__)}"


def _lookup(target: str) -> Any | None:
    """The object ``target`` names, found the way Hydra's ``_locate`` finds it but among the modules already
    imported (None if it is not there): importing runs a module's code, and every allowed object's module
    was imported when it was registered or looked up."""
    parts = target.split(".")
    obj = sys.modules.get(parts[0])
    for depth, part in enumerate(parts[1:], start=2):
        if obj is None:
            return None
        if hasattr(obj, part):
            obj = getattr(obj, part)
        elif isinstance(obj, ModuleType):  # where _locate would import the submodule
            obj = sys.modules.get(".".join(parts[:depth]))
        else:
            return None
    return obj


def moved_targets(node: Any) -> Any:
    """``node`` with every ``_target_`` named in :data:`MOVED_TARGETS` replaced by its new name (in place)."""
    for _, spec in _walk(node, ""):
        if isinstance(spec, dict) and isinstance(spec.get("_target_"), str) and spec["_target_"] in MOVED_TARGETS:
            spec["_target_"] = MOVED_TARGETS[spec["_target_"]]
    return node


def check_targets(node: Any, where: str, key: str = "", error: type[ValueError] = CheckpointError) -> None:
    """Raise ``error`` unless every ``_target_`` under ``node`` names an allowed object, and Hydra's other
    special keys have the types Hydra expects (a ``_partial_`` or ``_args_`` cannot smuggle a callable)."""
    allowed, missing = _allowed_objects()
    for path, spec in _walk(node, key):
        if not isinstance(spec, dict) or "_target_" not in spec:
            continue
        for flag in ("_partial_", "_recursive_"):
            if flag in spec and not isinstance(spec[flag], bool):
                raise error(f"{where}: {path}.{flag} is {spec[flag]!r}; expected true or false")
        if "_args_" in spec and not isinstance(spec["_args_"], list):
            raise error(f"{where}: {path}._args_ is a {type(spec['_args_']).__name__}; expected a list")
        target, at = spec["_target_"], f"{path}._target_" if path else "_target_"
        if not isinstance(target, str):
            raise error(f"{where}: {at} is a {type(target).__name__}; expected the dotted name of a plugin")
        if target in missing:  # nothing of it exists to call: building it fails on the missing package
            continue
        obj = _lookup(target)
        if obj is None or not any(obj is ok for ok in allowed):
            named = f"; it names {_name(obj)}" if obj is not None and _name(obj) != target else ""
            raise error(f"{where}: refuses to instantiate {target!r} at {at} (not a registered plugin nor an "
                        f"allowed optimiser, schedule or table{named})")


def stored_config(node: Any, where: str, key: str = "", error: type[ValueError] = CheckpointError) -> Any:
    """``node`` (read from a file) as a plain container that is safe to instantiate, moved targets renamed
    (:data:`MOVED_TARGETS`).

    ``where`` names the file in the one-line ``error``; ``key`` is where ``node`` sits in it."""
    plain = OmegaConf.to_container(node, resolve=False) if OmegaConf.is_config(node) else copy.deepcopy(node)
    plain = moved_targets(plain)
    refuse_interpolations(plain, where, key, error)
    check_targets(plain, where, key, error)
    return plain
