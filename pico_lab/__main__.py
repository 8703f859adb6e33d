"""``python -m pico_lab [task=NAME] [overrides]``: compose the config and dispatch the task.

In a sweep (``-m``) each job is fault-isolated: an exception is written to the job's
``error.txt`` and the sweep goes on; after the last job the command exits non-zero with one line that counts the
failed jobs and names their ``error.txt``. A job dir that already holds ``metrics.json`` is skipped, so
re-running a sweep into the same ``hydra.sweep.dir`` finishes only what is missing. Hydra rewrites a
job's ``.hydra/*.yaml`` before the job starts, so a run keeps a copy in ``.hydra/as_run/`` when it starts and
when it finishes, and a skipped one (or one refused: its folder is another process's or holds another config's
unfinished run) gets its own files back: the record says what the job ran with, not what the
re-run composed. A job whose config equals a finished job of the dirs in ``reuse.from`` copies that
job's results instead of running (:mod:`pico_lab.reuse`). Which folder a run writes to, its lock and resuming in
it: :mod:`pico_lab.runs`.

A user's mistake ends as one ``error:`` line with nothing before it: ``cli`` composes the command line once before
Hydra runs and checks the task name, the types of :data:`pico_lab.configs.CHECKED_TYPES` and the paths it names
(:func:`pico_lab.configs.check_composed`) without importing torch, so no run folder is made and the answer comes in
about a second. ``--help``: :func:`pico_lab.tasks.listing.project_help`; Hydra's own: ``--hydra-help``.
"""

from __future__ import annotations

import gc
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

from pico_lab import CONF_DIR, registry, runs
from pico_lab.configs import check_composed, check_types
from pico_lab.data.errors import DataError
from pico_lab.errors import CheckpointError, ConfigError, StorageError, instantiation_message, override_hints
from pico_lab.reuse import copy_results, find_reusable
from pico_lab.runs import AS_RUN

# torch and lightning (≈ 7 s of imports on 2 cores) are imported in ``main``, after the command line composes:
# a refused command line (a typo, an unknown option) is answered in about a second.

#: Errors a user can cause (a config value, a data file, a checkpoint): one ``error:`` line, exit code 1,
#: no traceback unless HYDRA_FULL_ERROR=1.
USER_ERRORS = (ConfigError, registry.RegistryError, DataError, CheckpointError, StorageError)

log = logging.getLogger("pico_lab")


#: This process's sweep jobs, and where each failed one left its record (``cli`` reports them after the sweep). Jobs
#: that a launcher runs in other processes (joblib, submitit) are not counted here: their ``error.txt`` and the
#: tables' ``sweep_summary.md`` record them.
_SWEEP_JOBS: list[Path] = []
_FAILED_JOBS: list[str] = []


def _holds_results(out: Path) -> bool:
    """Whether ``out`` holds a file besides Hydra's (``.hydra/``, the run log): a checkpoint, metrics, predictions,
    logs. Empty folders do not count: Lightning's logger makes ``logs/`` before the data are set up."""
    for path in out.rglob("*"):
        parts = path.relative_to(out).parts
        if parts[0] == ".hydra" or (len(parts) == 1 and path.suffix == ".log") or path.is_dir():
            continue
        return True
    return False


def _remove_unstarted_run(cfg: DictConfig) -> None:
    """Delete the run dir Hydra made if the run wrote nothing into it (:func:`_holds_results`)."""
    out = Path(cfg.paths.output_dir)
    if out.is_dir() and not _holds_results(out):
        shutil.rmtree(out)
        outputs = Path(cfg.paths.outputs_dir).resolve()
        for parent in (out.parent, out.parent.parent):  # runs/<experiment>/ and runs/ when they are left empty
            if parent.is_dir() and parent.resolve() != outputs and not any(parent.iterdir()):
                parent.rmdir()


def _keep_hydra_files(out: Path) -> None:
    hydra_dir = out / ".hydra"
    if hydra_dir.is_dir():
        (hydra_dir / AS_RUN).mkdir(exist_ok=True)
        for path in hydra_dir.glob("*.yaml"):
            shutil.copy2(path, hydra_dir / AS_RUN / path.name)


def _restore_hydra_files(out: Path, warn: bool = True) -> None:
    kept = out / ".hydra" / AS_RUN
    if not kept.is_dir():
        if warn:
            log.warning("%s: .hydra/ now holds this re-run's composition; the finished job kept no copy", out.name)
        return
    for path in kept.glob("*.yaml"):
        shutil.copy2(path, out / ".hydra" / path.name)


def _in_sweep() -> bool:
    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


@hydra.main(config_path=str(CONF_DIR), config_name="config", version_base="1.3")
def main(cfg: DictConfig):
    from pico_lab.hardware import log_precision
    from pico_lab.progress import log_above_progress_bars, metric_summary, quiet_third_party
    from pico_lab.provenance import machine_line

    quiet_third_party()
    log_above_progress_bars()
    try:
        task = registry.get("task", cfg.task)
    except registry.RegistryError as err:
        _remove_unstarted_run(cfg)
        sys.exit(f"error: task={cfg.task}: {err}")
    if not gc.get_freeze_count():
        # Once per process: what start-up made (modules, plugins, configs: ~600k objects, alive until exit) leaves the
        # collector's view, so a full collection (pico_lab.memory.return_freed_memory, Python's own) scans only what
        # the run makes: ~0 s instead of 1.0-1.5 s on a 2-core host. A sweep's later jobs are collected as usual.
        gc.freeze()
    out = Path(cfg.paths.output_dir)
    sweep = _in_sweep()
    if sweep:
        _SWEEP_JOBS.append(out)
    if sweep and (out / "metrics.json").is_file():
        log.info("skipping finished job %s (metrics.json exists)", out.name)
        _restore_hydra_files(out)
        previous = json.loads((out / "metrics.json").read_text())
        return _job_value(previous, cfg)
    lock = None
    try:
        if getattr(task, "writes_outputs", True) and runs.is_first_process():
            lock = runs.lock_run(out)  # held until the task ends: no second process writes this folder
            runs.check_unchanged(out, cfg)  # an unfinished run of another config is never continued
            _keep_hydra_files(out)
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
        check_types(cfg)
        if getattr(task, "writes_outputs", True):  # the tasks that run models (not list, report)
            log.info("data in %s, outputs in %s (PICO_LAB_HOME or the checkout; paths.root_dir overrides)",
                     cfg.paths.data_dir, cfg.paths.outputs_dir)
            log.info("%s", machine_line())
            log_precision(cfg)
        result = task(cfg)
    except runs.RunInUse as err:  # another process's folder: left as that process has it
        _restore_hydra_files(out, warn=False)
        if not sweep:
            sys.exit(f"error: {err}")
        _FAILED_JOBS.append(f"{out} (in use by another process)")
        log.error("job %s failed: %s", out.name, err)
        return _job_value(None, cfg)
    except (InstantiationException, *USER_ERRORS) as err:  # errors the user can cause: one line
        if isinstance(err, runs.RunChanged):
            _restore_hydra_files(out, warn=False)  # the record stays the folder's own run's
        cause = err.__cause__ if isinstance(err, InstantiationException) else err
        if isinstance(err, InstantiationException):
            message = str(cause) if isinstance(cause, USER_ERRORS) else instantiation_message(err, cfg)
        else:
            message = str(err)
        if sweep:
            (out / "error.txt").write_text(f"{type(cause or err).__name__}: {message}\n")
            _FAILED_JOBS.append(str(out / "error.txt"))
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
        _FAILED_JOBS.append(str(out / "error.txt"))
        log.error("job %s failed (%s: %s); the sweep goes on", out.name, type(err).__name__, err)
        return float("nan") if cfg.get("optimized_metric") else None
    finally:
        if lock is not None:
            lock.close()
    if not getattr(task, "writes_outputs", True):
        _remove_unstarted_run(cfg)
    elif sweep and (out / "metrics.json").is_file():
        _keep_hydra_files(out)
    if isinstance(result, dict) and result.get("mean"):
        log.info("%s", metric_summary(result))  # the run log's last line: the numbers a run is read for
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
    or key) or a task would refuse before it starts (an unknown task, a value of the wrong type, a path that does
    not exist: :func:`pico_lab.configs.check_composed`) as one ``error:`` line with a did-you-mean, ``None`` if it
    passes. Neither imports torch. Hydra's own flags and sweep syntax (values Hydra expands, not composes) are left
    to Hydra."""
    if any(a.startswith("-") for a in args) or any(
        token in a.split("=", 1)[-1] for a in args for token in _SWEEP_SYNTAX
    ):
        return None
    from hydra.core.global_hydra import GlobalHydra

    from pico_lab.configs import compose_config
    from pico_lab.tasks.listing import check_task

    try:
        cfg = compose_config(args)
    except Exception as err:  # noqa: BLE001 - any refusal of the command line becomes one line
        hints = override_hints(args)
        if hints:
            return "error: " + hints[0].removeprefix("hint: ")
        lines = [str(e).strip().splitlines()[0] for e in (err, err.__cause__) if e is not None and str(e).strip()]
        return "error: " + (" ".join(lines) or type(err).__name__)
    finally:
        GlobalHydra.instance().clear()  # hydra.main initialises its own
    try:
        check_task(str(cfg.task))
        check_composed(cfg)
    except USER_ERRORS as err:
        return f"error: {err}"
    except Exception:  # noqa: BLE001 - a value these checks cannot read (an interpolation): main reports it
        return None
    return None


def _failed_jobs_line() -> str:
    return f"error: {len(_FAILED_JOBS)} of {len(_SWEEP_JOBS)} sweep jobs failed; see " + ", ".join(_FAILED_JOBS)


def cli() -> None:
    """The console entry point: Hydra's ``main``; a command line Hydra or a task would refuse ends as one ``error:``
    line with a did-you-mean, before torch is imported (``HYDRA_FULL_ERROR=1``: Hydra's own report). ``--help``:
    the project's help. ``resume`` picks the run's folder here, before Hydra makes one
    (:func:`pico_lab.runs.resume_arguments`). A sweep with a failed job exits non-zero after its last job."""
    if any(a in ("--help", "-h") for a in sys.argv[1:]):  # Hydra's own: --hydra-help
        from pico_lab.tasks.listing import project_help

        print(project_help())
        return
    full_error = os.environ.get("HYDRA_FULL_ERROR") == "1"
    if runs.is_first_process():  # DDP's other ranks re-run this command line into the first one's folder
        try:
            sys.argv[1:] = runs.resume_arguments(sys.argv[1:])  # resume=DIR: with DIR's own overrides
        except ConfigError as err:
            if full_error:
                raise
            sys.exit(f"error: {err}")
    if not full_error:
        refused = _refused_command_line(sys.argv[1:])
        if refused:
            sys.exit(refused)
    try:
        main()
    except SystemExit as stop:
        if stop.code not in (0, None) and not isinstance(stop.code, str):  # Hydra's own composition errors
            for hint in override_hints([a for a in sys.argv[1:] if not a.startswith("-")]):
                print(hint, file=sys.stderr)
        if _FAILED_JOBS:  # a sweep callback (the tables) stopped first
            print(_failed_jobs_line(), file=sys.stderr)
        raise
    if _FAILED_JOBS:
        sys.exit(_failed_jobs_line())


def run() -> None:
    """``python -m pico_lab`` and the ``pico-lab`` script: :func:`cli` under tcmalloc where it is installed
    (:func:`pico_lab.memory.exec_under_tcmalloc`; ``PICO_LAB_ALLOCATOR=system`` keeps the C library's malloc)."""
    from pico_lab.memory import exec_under_tcmalloc

    exec_under_tcmalloc()
    cli()


if __name__ == "__main__":
    run()
