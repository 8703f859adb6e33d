"""``task=list``: every registered plugin, by kind, with the config files that target it.

Also what ``--help`` shows (the tasks, the config groups with their options) and what ``task=NAME`` is checked
against before torch is imported.

The built-in tasks are read from the source of ``pico_lab/tasks/`` (each ``register("task", NAME)`` decorator),
not imported: importing them imports torch and Lightning (about 7 s on 2 cores), which a refused ``task=`` or
``--help`` does not need. Tasks of installed plugins are known only once the plugins are imported
(:func:`pico_lab.registry.discover`).
"""

from __future__ import annotations

import ast
import textwrap
from functools import lru_cache
from importlib.metadata import entry_points
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from pico_lab import registry
from pico_lab.configs import config_groups, config_targets
from pico_lab.errors import ConfigError, did_you_mean
from pico_lab.hardware import choose_precision

TASKS_DIR = Path(__file__).resolve().parent


@registry.register("task", "list")
def list_plugins(cfg: DictConfig | None = None) -> list[tuple[str, str, str]]:
    """Every registered plugin, by kind, with the config files that target it (printed; returned as rows)."""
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


def _registered_task(decorator: ast.expr) -> str | None:
    """NAME of a ``register("task", NAME)`` / ``registry.register("task", NAME)`` decorator, else None."""
    if not isinstance(decorator, ast.Call) or len(decorator.args) != 2:
        return None
    func = decorator.func
    called = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
    kind, name = decorator.args
    if (
        called == "register"
        and isinstance(kind, ast.Constant)
        and kind.value == "task"
        and isinstance(name, ast.Constant)
    ):
        return str(name.value)
    return None


def _summary(docstring: str | None) -> str:
    """The first line of a docstring, without reST markup or a leading ``task=NAME …:``."""
    line = (docstring or "").strip().splitlines()[0] if (docstring or "").strip() else ""
    if line.startswith("``task="):
        line = line.partition(": ")[2] or line
    line = line.replace("``", "").rstrip(".")
    return line[:1].lower() + line[1:]


@lru_cache(maxsize=1)
def builtin_tasks() -> dict[str, str]:
    """Name -> one-line summary of every task registered in ``pico_lab/tasks/``, read from the source (the
    function's docstring where a module registers several tasks, else the module's)."""
    tasks: dict[str, str] = {}
    for path in sorted(TASKS_DIR.glob("*.py")):
        module = ast.parse(path.read_text())
        found = [
            (name, node)
            for node in ast.walk(module)
            if isinstance(node, ast.FunctionDef)
            for name in map(_registered_task, node.decorator_list)
            if name
        ]
        for name, node in found:
            tasks[name] = _summary(ast.get_docstring(node) if len(found) > 1 else ast.get_docstring(module))
    return tasks


def has_plugin_packages() -> bool:
    """Whether an installed package registers plugins (``pico_lab.plugins`` entry points): they may add tasks."""
    return bool(entry_points(group=registry.ENTRY_POINT_GROUP))


def check_task(name: str) -> None:
    """A :class:`ConfigError` with a did-you-mean when ``name`` is no built-in task and no plugin package is
    installed (a plugin's task is checked by :func:`pico_lab.registry.get` once the plugins are imported)."""
    tasks = builtin_tasks()
    if name in tasks or has_plugin_packages():
        return
    raise ConfigError(
        f"task={name}: unknown task plugin {name!r}{did_you_mean(name, tasks)}; "
        f"known task plugins: {', '.join(sorted(tasks))}"
    )


#: ``python -m pico_lab --help``: what PiCo-Lab is, then how to start (the README's commands).
ABOUT = """\
PiCo-Lab: a plugin-based Lightning + Hydra framework for robust robotic visual anomaly detection: PiCo and the methods
it is compared with (Dinomaly, RD++, MSFlow, INP-Former, PatchCore) on PiCo-Sim (rendered with MuJoCo) or M2AD data.

usage: python -m pico_lab [task=NAME] [GROUP=OPTION ...] [key=value ...]     (-m KEY=A,B: a sweep, one job per value)

quick start:
  python -m pico_lab                                 # the main job: PiCo on PiCo-Sim small (rendered on first use)
  python -m pico_lab +experiment=smoke               # a few real steps of the toy model (seconds)
  python -m pico_lab task=list                       # every registered plugin and its config file
  python -m pico_lab -m +experiment=smoke seed=0,1   # a sweep: one job folder per override set
  python -m pico_lab data=m2ad data.root=/data/M2AD_256                  # real M2AD data
  python -m pico_lab task=predict ckpt=RUN/checkpoints/last.ckpt input=FOLDER_OR_IMAGE
  python -m pico_lab task=export ckpt=RUN/checkpoints/last.ckpt          # ONNX"""

#: The command lines of :data:`ABOUT` (tests compose each one).
QUICK_START = [line.split("#")[0].split()[3:] for line in ABOUT.splitlines() if line.startswith("  python -m")]


def project_help() -> str:
    """The text of ``python -m pico_lab --help``: the tasks, the config groups with their options (installed
    plugins' included), the precision advice and where outputs go. Imports no torch."""
    tasks = builtin_tasks()
    width = max(map(len, tasks))
    lines = [ABOUT, "", "tasks (task=NAME, default train):"]
    lines += [f"  {name:<{width}}  {summary}" for name, summary in sorted(tasks.items())]
    if has_plugin_packages():
        lines.append("  (installed plugins may add tasks: task=list shows every registered one)")
    groups = config_groups()
    lines += ["", "config groups (GROUP=OPTION; +experiment=NAME adds an experiment; installed plugins' included):"]
    width = max(map(len, groups))
    for group, options in groups.items():
        lines += textwrap.wrap(
            ", ".join(options),
            118,
            initial_indent=f"  {group:<{width}}  ",
            subsequent_indent=" " * (width + 4),
            break_on_hyphens=False,
        )
    chosen, why = choose_precision("auto", "cpu")
    lines += [
        "",
        "precision=auto|fp32|bf16: auto (default) runs bf16 where the hardware runs it natively (CPU flag",
        "  amx_bf16 or avx512_bf16, a GPU of compute capability >= 8.0), else fp32 (emulated bf16 is several times",
        f"  slower); fp32 and bf16 force either. On this CPU auto chooses {chosen}: {why}.",
        "",
        "outputs: outputs/runs/<experiment_name>/<time>/ (task=predict: outputs/predict/<time>/, task=export:",
        "  outputs/export/<time>/), data in data/, both under $PICO_LAB_HOME or the checkout (paths.root_dir",
        "  overrides).",
        "Hydra's own help (its flags, --cfg job to print the composed config): python -m pico_lab --hydra-help",
    ]
    return "\n".join(lines)
