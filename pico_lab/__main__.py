"""``python -m pico_lab [task=NAME] [overrides]``: compose the config and dispatch the task.

In a sweep (``-m``) each job is fault-isolated: an exception is written to the job's
``error.txt`` and the sweep goes on; a job dir that already holds ``metrics.json`` is skipped, so
re-running a sweep into the same ``hydra.sweep.dir`` finishes only what is missing. Hydra rewrites a
job's ``.hydra/*.yaml`` before the job starts, so a finished job keeps a copy in ``.hydra/as_run/``
and a skipped one gets its own files back: the record says what the job ran with, not what the
re-run composed. A job whose config equals a finished job of the dirs in ``reuse.from`` copies that
job's results instead of running (:mod:`pico_lab.reuse`).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import sys
import traceback
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.errors import InstantiationException
from hydra.types import RunMode
from omegaconf import DictConfig

from pico_lab import CONF_DIR, registry
from pico_lab.data.errors import DataError
from pico_lab.errors import CheckpointError, ConfigError, instantiation_message, override_hints
from pico_lab.reuse import copy_results, find_reusable

# torch and lightning (≈ 7 s of imports on 2 cores) are imported in ``main``, after the command line composes:
# a refused command line (a typo, an unknown option) is answered in about a second.

#: Errors a user can cause (a config value, a data file, a checkpoint): one ``error:`` line, exit code 1,
#: no traceback unless HYDRA_FULL_ERROR=1.
USER_ERRORS = (ConfigError, registry.RegistryError, DataError, CheckpointError)

log = logging.getLogger("pico_lab")


def _remove_unstarted_run(cfg: DictConfig) -> None:
    """Delete the run dir Hydra made if it holds nothing but Hydra's own files."""
    out = Path(cfg.paths.output_dir)
    if out.is_dir() and all(p.name == ".hydra" or p.suffix == ".log" for p in out.iterdir()):
        shutil.rmtree(out)
        outputs = Path(cfg.paths.outputs_dir).resolve()
        for parent in (out.parent, out.parent.parent):  # runs/<experiment>/ and runs/ when they are left empty
            if parent.is_dir() and parent.resolve() != outputs and not any(parent.iterdir()):
                parent.rmdir()


AS_RUN = "as_run"  # .hydra/as_run/: the Hydra files a finished sweep job ran with


def _keep_hydra_files(out: Path) -> None:
    hydra_dir = out / ".hydra"
    if hydra_dir.is_dir():
        (hydra_dir / AS_RUN).mkdir(exist_ok=True)
        for path in hydra_dir.glob("*.yaml"):
            shutil.copy2(path, hydra_dir / AS_RUN / path.name)


def _restore_hydra_files(out: Path) -> None:
    kept = out / ".hydra" / AS_RUN
    if not kept.is_dir():
        log.warning("%s: .hydra/ now holds this re-run's composition; the finished job kept no copy", out.name)
        return
    for path in kept.glob("*.yaml"):
        shutil.copy2(path, out / ".hydra" / path.name)


def _in_sweep() -> bool:
    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


@hydra.main(config_path=str(CONF_DIR), config_name="config", version_base="1.3")
def main(cfg: DictConfig):
    from pico_lab.hardware import warn_if_bf16_is_emulated
    from pico_lab.progress import quiet_third_party
    from pico_lab.tasks.common import check_top_level_types

    quiet_third_party()
    log.info("data in %s, outputs in %s (PICO_LAB_HOME or the checkout; paths.root_dir overrides)",
             cfg.paths.data_dir, cfg.paths.outputs_dir)
    try:
        task = registry.get("task", cfg.task)
    except registry.RegistryError as err:
        _remove_unstarted_run(cfg)
        sys.exit(f"error: task={cfg.task}: {err}")
    out = Path(cfg.paths.output_dir)
    sweep = _in_sweep()
    if sweep and (out / "metrics.json").is_file():
        log.info("skipping finished job %s (metrics.json exists)", out.name)
        _restore_hydra_files(out)
        previous = json.loads((out / "metrics.json").read_text())
        return _job_value(previous, cfg)
    reuse = cfg.get("reuse") or {}
    if sweep and reuse.get("from"):
        source = find_reusable(cfg, list(reuse["from"]), list(reuse.get("ignore") or []))
        if source is not None:
            log.info("reusing finished job %s for %s (same config; reuse.from)", source, out.name)
            copy_results(source, out)
            _keep_hydra_files(out)
            reused = json.loads((out / "metrics.json").read_text())
            return _job_value(reused, cfg)
    (out / "error.txt").unlink(missing_ok=True)
    try:
        check_top_level_types(cfg)
        if getattr(task, "writes_outputs", True):  # the tasks that run models (not list, report)
            warn_if_bf16_is_emulated(cfg)
        result = task(cfg)
    except (InstantiationException, *USER_ERRORS) as err:  # errors the user can cause: one line
        cause = err.__cause__ if isinstance(err, InstantiationException) else err
        if isinstance(err, InstantiationException):
            message = str(cause) if isinstance(cause, USER_ERRORS) else instantiation_message(err, cfg)
        else:
            message = str(err)
        if sweep:
            (out / "error.txt").write_text(f"{type(cause or err).__name__}: {message}\n")
            log.error("job %s failed: %s", out.name, message)
            return None
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        _remove_unstarted_run(cfg)
        sys.exit(f"error: {message}")
    except Exception as err:
        if not sweep:
            raise
        (out / "error.txt").write_text(traceback.format_exc() + f"\n{type(err).__name__}: {err}\n")
        log.error("job %s failed (%s: %s); the sweep goes on", out.name, type(err).__name__, err)
        return float("nan") if cfg.get("optimized_metric") else None
    if not getattr(task, "writes_outputs", True):
        _remove_unstarted_run(cfg)
    elif sweep and (out / "metrics.json").is_file():
        _keep_hydra_files(out)
    return _job_value(result, cfg)


def _job_value(metrics: dict | None, cfg: DictConfig):
    """What a job returns: the metrics, or the value of ``optimized_metric`` when a sweeper optimises one."""
    return _optimized_value(metrics, cfg.optimized_metric) if cfg.get("optimized_metric") else metrics


def _optimized_value(metrics: dict | None, name: str) -> float:
    """The class-mean value a hyper-parameter sweeper maximises (NaN for a failed job)."""
    if not metrics:
        return float("nan")
    if name not in metrics.get("mean", {}):
        raise ConfigError(f"optimized_metric={name!r} is not in metrics.json; known: {sorted(metrics.get('mean', {}))}")
    value = metrics["mean"][name]
    return float("nan") if value is None else float(value)


_SWEEP_SYNTAX = (",", "range(", "choice(", "glob(", "interval(", "shuffle(", "sort(")


def _refused_command_line(args: list[str]) -> str | None:
    """Compose the command line once before Hydra does: what Hydra would refuse (an unknown group option
    or key) as one ``error:`` line with a did-you-mean, ``None`` if it composes. Hydra's own flags and
    sweep syntax (values Hydra expands, not composes) are left to Hydra."""
    if any(a.startswith("-") for a in args) or any(
        token in a.split("=", 1)[-1] for a in args for token in _SWEEP_SYNTAX
    ):
        return None
    from hydra.core.global_hydra import GlobalHydra

    from pico_lab.configs import compose_config

    try:
        compose_config(args)
        return None
    except Exception as err:  # noqa: BLE001 - any refusal of the command line becomes one line
        hints = override_hints(args)
        if hints:
            return "error: " + hints[0].removeprefix("hint: ")
        lines = [str(e).strip().splitlines()[0] for e in (err, err.__cause__) if e is not None and str(e).strip()]
        return "error: " + (" ".join(lines) or type(err).__name__)
    finally:
        GlobalHydra.instance().clear()  # hydra.main initialises its own


def cli() -> None:
    """The console entry point: Hydra's ``main``; a command line Hydra would refuse ends as one ``error:`` line
    with a did-you-mean (``HYDRA_FULL_ERROR=1``: Hydra's own report)."""
    if os.environ.get("HYDRA_FULL_ERROR") != "1":
        refused = _refused_command_line(sys.argv[1:])
        if refused:
            sys.exit(refused)
    try:
        main()
    except SystemExit as stop:
        if stop.code not in (0, None) and not isinstance(stop.code, str):  # Hydra's own composition errors
            for hint in override_hints([a for a in sys.argv[1:] if not a.startswith("-")]):
                print(hint, file=sys.stderr)
        raise


if __name__ == "__main__":
    cli()
