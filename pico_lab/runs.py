"""Which folder a run writes to, and that one process at a time writes there.

Folders: single runs get ``runs/<experiment_name>/<start time to the microsecond>/`` (``conf/hydra/default.yaml``:
two runs started in the same second do not share a folder; the names sort by start time, and "newest" below is the
last name in that order), sweep jobs ``<sweep dir>/<overrides>/``.

Locks: a run holds an exclusive ``flock`` on ``.hydra/run.lock`` in its folder for its whole task; a second process
that finds it held stops with one line naming the folder (:func:`lock_run`), so no two processes write one folder.
Hydra writes ``.hydra/*.yaml`` before a task can take the lock; a refused run puts back the holder's copy of them
(``.hydra/as_run/``, kept when the holder took the lock).

Resuming: a run continues only in its own folder, and only the run that has this config. Hydra makes the run dir
before the task starts, so a single run's folder is chosen on the command line, before Hydra runs
(:func:`resume_arguments`, called by ``cli``): ``resume=true`` adds ``hydra.run.dir=`` the newest unfinished run
(``checkpoints/last.ckpt``, no ``metrics.json``) whose config equals this one, and ``resume=DIR`` resumes ``DIR``
with its saved overrides. A sweep job's folder is named by its overrides, so it is its own; ``main`` checks that its
unfinished run has this config (:func:`check_unchanged`, against ``.hydra/as_run/``, the Hydra files the run started
with, which Hydra's rewrite of ``.hydra/*.yaml`` before each job does not touch).

"This config" is what :mod:`pico_lab.reuse` compares (the stored, unresolved ``.hydra/config.yaml`` without
``hydra``, ``paths``, ``reuse``, ``resume``), less :data:`NOT_COMPARED_ON_RESUME`.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from typing import IO

from omegaconf import DictConfig, OmegaConf

from pico_lab.errors import ConfigError
from pico_lab.reuse import comparable

LOCK = "run.lock"  # .hydra/run.lock
AS_RUN = "as_run"  # .hydra/as_run/: the Hydra files the run started with (refreshed when a sweep job finishes)

#: Also not compared when deciding whether a folder's run is this run: callbacks watch a run (checkpoint cadence,
#: progress lines, the evaluator that scores the final weights, a test's fault injection) and do not change the
#: weights it ends with; a resumed run's ``.hydra/config.yaml`` records the ones it ran with.
NOT_COMPARED_ON_RESUME = ("callbacks",)


class RunInUse(ConfigError):
    """The run folder is locked by another process."""


class RunChanged(ConfigError):
    """The run folder holds an unfinished run whose config differs from this one's."""


def is_first_process() -> bool:
    """False in the other processes of a multi-process run: Lightning's DDP re-runs the command line per rank into
    the folder the first process chose and holds."""
    return all(os.environ.get(name, "0") in ("", "0") for name in ("LOCAL_RANK", "RANK", "SLURM_PROCID"))


def lock_run(folder: Path) -> IO:
    """Hold ``folder``'s lock until the returned file is closed; :class:`RunInUse` when another process holds it."""
    path = folder / ".hydra" / LOCK
    path.parent.mkdir(parents=True, exist_ok=True)
    handle = path.open("a")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        raise RunInUse(f"{folder} is in use by another process (it holds {path}); wait until it ends, "
                       "or run into another folder") from None
    return handle


def is_unfinished(folder: Path) -> bool:
    """A run that can be continued: it has a checkpoint and no ``metrics.json``."""
    return (folder / "checkpoints" / "last.ckpt").is_file() and not (folder / "metrics.json").exists()


def _recorded(folder: Path, name: str) -> Path | None:
    for path in (folder / ".hydra" / AS_RUN / name, folder / ".hydra" / name):
        if path.is_file():
            return path
    return None


def recorded_config(folder: Path) -> dict | None:
    """The config ``folder``'s run started with (``.hydra/as_run/``, else ``.hydra/config.yaml``), unresolved."""
    path = _recorded(folder, "config.yaml")
    return OmegaConf.to_container(OmegaConf.load(path), resolve=False) if path else None


def task_config(cfg: DictConfig) -> dict:
    """``cfg`` as Hydra stores it in ``.hydra/config.yaml``: unresolved, without the ``hydra`` node."""
    config = OmegaConf.to_container(cfg, resolve=False)
    config.pop("hydra", None)
    return config


def _flat(node, prefix: str = "") -> dict:
    if isinstance(node, dict) and node:
        flat: dict = {}
        for key, value in node.items():
            flat.update(_flat(value, f"{prefix}{key}."))
        return flat
    return {prefix.rstrip("."): node}


def differing_keys(recorded: dict, wanted: dict) -> list[str]:
    """The dotted keys whose values differ between two stored configs (those not compared left out)."""
    old, new = (_flat(comparable(c, NOT_COMPARED_ON_RESUME)) for c in (recorded, wanted))
    missing = object()
    return sorted(k for k in old.keys() | new.keys() if old.get(k, missing) != new.get(k, missing))


def named(keys: list[str], limit: int = 6) -> str:
    """``a, b and 3 more``: keys for one line."""
    shown = ", ".join(keys[:limit])
    return shown + (f" and {len(keys) - limit} more" if len(keys) > limit else "")


def check_unchanged(folder: Path, cfg: DictConfig) -> None:
    """:class:`RunChanged` when ``folder`` holds an unfinished run whose recorded config (``.hydra/as_run/``)
    differs from ``cfg``. A folder without that record (one made before it was kept) is not compared."""
    kept = folder / ".hydra" / AS_RUN / "config.yaml"
    if not is_unfinished(folder) or not kept.is_file():
        return
    keys = differing_keys(OmegaConf.to_container(OmegaConf.load(kept), resolve=False), task_config(cfg))
    if keys:
        raise RunChanged(f"{folder} holds an unfinished run with another config ({named(keys)} differ; its own is "
                         f"in .hydra/{AS_RUN}/): run it with the overrides it started with, or move the folder away "
                         "to start afresh")


def unfinished_runs(root: Path) -> list[Path]:
    """The unfinished runs under ``root`` that record their config, newest first."""
    folders = sorted(root.glob("*"), reverse=True) if root.is_dir() else []
    return [f for f in folders if is_unfinished(f) and _recorded(f, "config.yaml")]


def resume_candidate(root: Path, wanted: dict) -> Path | None:
    """The newest unfinished run under ``root`` whose config equals ``wanted``; ``None`` when there is no unfinished
    run; a :class:`ConfigError` naming the differing keys when there are some but none has this config."""
    unfinished = unfinished_runs(root)
    for folder in unfinished:
        if not differing_keys(recorded_config(folder), wanted):
            return folder
    if not unfinished:
        return None
    newest = unfinished[0]
    raise ConfigError(
        f"resume=true: no unfinished run in {root} has this config; the newest, {newest.name}, differs in "
        f"{named(differing_keys(recorded_config(newest), wanted))}: continue it as it was with resume={newest}, "
        "or start afresh with resume=false"
    )


def _key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~")


def _quoted(path: Path) -> str:
    """``path`` as one override value (a sweep job's folder name holds ``,`` and ``=``)."""
    text = str(path)
    return f"'{text}'" if "'" not in text else f'"{text}"'


def resume_arguments(args: list[str]) -> list[str]:
    """The command line of a single run given ``resume``, with ``hydra.run.dir`` set to the folder it resumes in
    (``args`` as they are when it resumes none): for ``resume=DIR`` that run, with the overrides it was started
    with (``DIR/.hydra/overrides.yaml``) and the given ones that leave its config as it is (the others are refused,
    named), run alone; for ``resume=true`` the newest unfinished run of its run dir's parent whose config equals
    this one (:func:`resume_candidate`). With ``resume=true``, a task other than ``train``, a sweep, a command line
    with Hydra flags or an explicit ``hydra.run.dir`` is left as it is (``main`` checks a sweep job's and an explicit
    folder)."""
    given = [a for a in args if _key(a) == "resume"]
    if any(a.startswith("-") for a in args) or not given:
        return args
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.types import RunMode

    try:
        resume = OverridesParser.create().parse_override(given[-1]).value()
    except Exception:  # noqa: BLE001 - Hydra itself reports an override it cannot parse
        return args
    try:
        if isinstance(resume, str):
            folder = Path(resume)
            args = _resume_folder(args, folder)
        else:
            try:
                cfg = _compose(args)
            except Exception:  # noqa: BLE001 - Hydra itself reports a command line that does not compose
                return args
            if (not resume or cfg.get("task") != "train" or cfg.hydra.mode == RunMode.MULTIRUN
                    or any(_key(a) == "hydra.run.dir" for a in args)):
                return args
            folder = resume_candidate(Path(cfg.hydra.run.dir).parent, task_config(cfg))
            if folder is None:
                return args  # train says it starts afresh
        lock_run(folder).close()  # refused now, before Hydra rewrites the folder's .hydra/
        return [*args, f"hydra.run.dir={_quoted(folder)}"]
    finally:
        GlobalHydra.instance().clear()  # hydra.main initialises its own


def _compose(overrides: list[str]) -> DictConfig:
    from pico_lab.configs import compose_config

    return compose_config(overrides)


def _changed_keys(recorded: dict, overrides: list[str]) -> list[str]:
    try:
        return differing_keys(recorded, task_config(_compose(overrides)))
    except Exception as err:  # noqa: BLE001 - an override that does not compose with the saved ones changes them
        return [f"(they do not compose: {(str(err).strip() or type(err).__name__).splitlines()[0]})"]


def _resume_folder(args: list[str], folder: Path) -> list[str]:
    """``resume=DIR``: DIR's saved overrides plus the given ones, when together they compose DIR's saved config."""
    recorded = recorded_config(folder)
    if recorded is None:
        raise ConfigError(f"resume={folder}: no {folder / '.hydra' / 'config.yaml'}; expected a run folder "
                          "(outputs/runs/<experiment_name>/<timestamp>)")
    if (folder / "metrics.json").exists():
        raise ConfigError(f"resume={folder}: that run is finished ({folder / 'metrics.json'} exists); "
                          "nothing to resume")
    overrides = _recorded(folder, "overrides.yaml")
    saved = [str(o) for o in (OmegaConf.load(overrides) if overrides else []) if _key(str(o)) != "resume"]
    given = [a for a in args if a not in saved]  # the run's own overrides, repeated, are not given twice
    keys = _changed_keys(recorded, [*saved, *given])
    if keys:
        changing = [a for a in given if _key(a) != "resume" and _changed_keys(recorded, [*saved, a])]
        if changing:
            raise ConfigError(f"resume={folder}: {', '.join(changing)} would change its saved config "
                              f"({named(keys)}; {folder}/.hydra/config.yaml): resume it without "
                              f"{'them' if len(changing) > 1 else 'it'}, or start a new run")
        raise ConfigError(f"resume={folder}: its overrides no longer compose its saved config ({named(keys)} differ: "
                          "the config files changed since it ran); start a new run")
    return [*saved, *given, "hydra.mode=RUN"]  # a sweep job resumed alone runs as a single run in its folder
