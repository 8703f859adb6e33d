"""``task=report run=DIR``: rebuild every table and figure of a run or sweep from saved predictions.

A run dir (one with ``predictions/``) gets ``metrics.json``, ``metrics_per_class.{csv,md}``,
``qualitative.png``, ``roc.png`` and, where it has an illumination split, ``map_regions.csv``
(:mod:`pico_lab.reports.map_regions`) recomputed — no model, no retraining. A sweep dir (one with
``multirun.yaml``, or job folders with ``.hydra/overrides.yaml``) gets that for every job that kept its
predictions, then the sweep's own tables, rebuilt by the table callbacks named in its ``multirun.yaml`` — or,
where there is none, in the experiment its jobs name. A committed sweep (``outputs/reference/<experiment>/``) is
the second kind: its jobs' configs and metrics, not ``multirun.yaml``, which holds the paths of the machine it ran
on; its tables rebuild from the jobs' ``metrics.json`` alone.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from hydra.utils import instantiate
from omegaconf import DictConfig, ListConfig, OmegaConf

from pico_lab.evaluation.evaluate import EvaluationSettings, evaluate_predictions
from pico_lab.evaluation.predictions import PredictionsError, load_predictions
from pico_lab.evaluation.tables import write_tables
from pico_lab.registry import register
from pico_lab.reports.figures import run_figures, save_figures
from pico_lab.reports.map_regions import map_regions, run_settings, save_map_regions
from pico_lab.safe_config import stored_config
from pico_lab.tasks.common import ConfigError

log = logging.getLogger(__name__)
EXPECTED = ("predictions/{predictions.csv,maps.npy,masks.npy,meta.json} (a run), or multirun.yaml or job folders "
            "with .hydra/overrides.yaml (a sweep)")


def report_run(run: Path) -> list[Path]:
    pred = load_predictions(run / "predictions")  # a damaged or edited file: one line, before any image is read
    pred.check_finite()  # a NaN named by its image, not by a position in the metric's arrays
    metrics = evaluate_predictions(pred, _stored_settings(pred.meta, run / "predictions" / "meta.json"),
                                   pred.meta.get("image_threshold"))
    metrics["predictions"] = "predictions"
    metrics["evaluator_sigma"] = pred.meta.get("evaluator_sigma", 0.0)
    figures = run_figures(pred)  # first: a figure that cannot be drawn stops the report before it writes anything
    regions = map_regions(pred, run_settings(run))  # likewise an image it cannot read (None: no split)
    for key in ("validation", "provenance"):  # the validation loss and threshold, what made the run: kept in meta
        if pred.meta.get(key):
            metrics[key] = pred.meta[key]
    (run / "metrics.json").write_text(json.dumps(metrics, indent=2))
    written = [run / "metrics.json", *write_tables(metrics, run), *save_figures(figures, run)]
    return written + ([save_map_regions(regions, run)] if regions is not None else [])


def _stored_settings(meta: dict, path: Path) -> EvaluationSettings:
    """The evaluation settings ``meta.json`` records; an unknown key or a value of the wrong type is one line."""
    return EvaluationSettings.from_mapping(meta.get("settings") or {}, f"{path}: settings", PredictionsError)


def _job_overrides(sweep: Path) -> list[Path]:
    return sorted(sweep.glob("*/.hydra/overrides.yaml"))


def sweep_callbacks(sweep: Path) -> tuple[dict, str]:
    """The sweep's ``hydra.callbacks`` and where they were read: its ``multirun.yaml``, else the config its first
    job's ``.hydra/overrides.yaml`` composes (the experiment those overrides name)."""
    multirun = sweep / "multirun.yaml"
    if multirun.is_file():
        stored = OmegaConf.to_container(OmegaConf.load(multirun), resolve=False)
        return (stored.get("hydra") or {}).get("callbacks") or {}, str(multirun)
    from pico_lab.configs import compose_config

    first = _job_overrides(sweep)[0]
    overrides = OmegaConf.load(first)
    if not isinstance(overrides, ListConfig) or not all(isinstance(o, str) for o in overrides):
        raise ConfigError(f"{first}: expected a list of override strings (Hydra's overrides.yaml)")
    composed = compose_config(list(overrides))
    return OmegaConf.to_container(composed.hydra.callbacks, resolve=False) or {}, f"the config of {first}"


def report_sweep(sweep: Path) -> list[Path]:
    written = []
    for job in sorted(p for p in sweep.iterdir() if (p / "predictions").is_dir()):
        written += report_run(job)
    callbacks, source = sweep_callbacks(sweep)
    for name, spec in callbacks.items():
        # Only our own table callbacks are rebuilt. A sweep file could still name any code (a name under
        # pico_lab.reports. walks to any object, an argument nests any _target_), so what is built passes the gate.
        target = spec.get("_target_") if isinstance(spec, dict) else None
        if not str(target or "").startswith("pico_lab.reports."):
            log.warning("skipping hydra.callbacks.%s (%s): not a pico_lab.reports table", name, target)
            continue
        spec = stored_config(spec, source, f"hydra.callbacks.{name}", ConfigError)
        callback = instantiate(spec)
        if hasattr(callback, "build"):
            written += callback.build(sweep)
    return written


@register("task", "report")
def report(cfg: DictConfig) -> list[str]:
    if not cfg.get("run"):
        raise ConfigError(f"task=report needs run=DIR: a run or sweep directory holding {EXPECTED}")
    target = Path(cfg.run)
    if (target / "predictions").is_dir():
        written = report_run(target)
    elif (target / "multirun.yaml").is_file() or _job_overrides(target):
        written = report_sweep(target)
    else:
        raise ConfigError(f"run={target}: found neither {EXPECTED}")
    print(f"rebuilt {len(written)} file(s) in {target}")
    return [str(p) for p in written]


report.writes_outputs = False  # it writes into run=DIR, not a run dir of its own
