"""The closed-loop evaluation behind ``task=active`` (``python -m pico_lab +experiment=active``; paper §4.4, Fig. 6).

Order of work, so that nothing about the cases can depend on the model:

1. the data config the model was (or will be) trained on: the checkpoint's (``ckpt=PATH``) or ``cfg.data``;
2. every environment of ``active.envs`` generates (or reads from its cache) its hard cases from
   ground truth only, and ``cases_<env>.json`` is written to the run dir; one that cannot make
   ``active.num_cases`` runs the balanced part of those it made, one that makes none (or cannot be
   set up) is not run — both recorded (``metrics.json`` ``envs``, notes in ``active.md``, ``run.md``)
   while the run goes on with the others;
   Each also makes its normal calibration cases (``active.calibration``: objects that are not test objects);
3. the model: ``ckpt=PATH`` (checked against ``model=`` when given on the command line), or the
   default trained first by ``task=train`` into ``<run>/train/``;
4. calibration on the normal calibration cases only (:mod:`pico_lab.active.calibration`): a passive pass
   gives tau, the U prior and the score reference per class and light (and the passive baselines'
   thresholds, each on its own reference); the pre-scan (:mod:`pico_lab.active.prescan`) scores every
   candidate pose of every calibration and test case, reached by the loop's own move from the start
   (``prescan.jsonl``: the ceiling, and the score oracle's privilege); then every policy runs its own loop
   on the calibration cases and gets a threshold per budget at ``active.false_positive_rate`` -> ``calibration.json``;
5. every policy of ``active.policies`` on every environment's hard cases, the passive baselines of
   ``active.passive_models`` at the starting views;
6. ``active.{md,csv,tex}``, ``active_kinds.*``, ``active_tests.*``, ``active_ceiling.*`` (found of findable,
   per policy; ``active.ceiling``), ``active_ceiling_kinds.*``, ``active_defect_types.*``, ``fig6a_uncertainty.png``,
   ``fig6b_accuracy.png``, ``strips/``, ``results.jsonl``, ``prescan.jsonl``, ``metrics.json``.
"""

from __future__ import annotations

import copy
import json
import logging
import math
import platform
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf, open_dict

from pico_lab import registry
from pico_lab.safe_config import stored_config
from pico_lab.tasks.common import ConfigError, output_dir

if TYPE_CHECKING:  # the records only; the modules are imported where the run needs them
    from pico_lab.active.calibration import Calibration
    from pico_lab.active.loop import CaseResult
    from pico_lab.active.prescan import CasePrescan

log = logging.getLogger(__name__)


class PassiveRows(NamedTuple):
    """The passive baselines' checkpoints (model name -> path) and a note for each default one not found."""

    checkpoints: dict[str, str]
    notes: list[str]


class CodeVersion(NamedTuple):
    """The code's commit (``-dirty`` when files differ from it) and those files (``git status --porcelain`` lines)."""

    commit: str
    dirty: list[str]


@dataclass
class EnvRun:
    """One environment's calibration and hard cases (:func:`calibrate_and_run`): the calibration, each policy's
    case results (policy -> cases, in the order run), each passive baseline's outcomes (name -> 1 where its
    decision at the starting view was right, one per completed case) and the pre-scans (case id -> pre-scan)."""

    calibration: Calibration
    results: dict[str, list[CaseResult]]
    passive_outcomes: dict[str, list[int]]
    prescans: dict[str, CasePrescan]


def _targets(node) -> list[str]:
    if isinstance(node, dict):
        return ([node["_target_"]] if "_target_" in node else []) + [t for v in node.values() for t in _targets(v)]
    if isinstance(node, list):
        return [t for v in node for t in _targets(v)]
    return []


def data_config(cfg: DictConfig) -> dict:
    """The model's data config: from the checkpoint when given (read, not built: no model exists yet).

    A ``model=`` chosen on the command line that the checkpoint was not built from fails here, before
    any case is generated.
    """
    if cfg.get("ckpt"):
        from pico_lab.models.loading import CheckpointError, read_checkpoint
        from pico_lab.tasks.predict import chosen_model

        try:
            config = read_checkpoint(cfg.ckpt)["hyper_parameters"]["config"]
        except CheckpointError as err:
            raise ConfigError(str(err)) from err
        wanted = chosen_model(cfg)
        if wanted is not None and _targets(wanted) != _targets(config.get("model", {})):
            raise ConfigError(
                f"checkpoint {cfg.ckpt} holds a model built from {_targets(config.get('model'))[:4]}…, "
                f"but the config asks for {_targets(wanted)[:4]}…"
            )
        if "data" not in config:
            raise ConfigError(f"checkpoint {cfg.ckpt} stores no data config; expected one written by task=train")
        # the file's data config is data: it builds the datamodule and the environments read it
        return stored_config(config["data"], f"checkpoint {cfg.ckpt}", "hyper_parameters.config.data", ConfigError)
    return OmegaConf.to_container(cfg.data, resolve=True)


def instantiate_plugins(node, kind: str) -> dict:
    """``{name: object}`` for a dict of plugin configs (entries set to null are skipped)."""
    out = {}
    for name, spec in (node or {}).items():
        if spec is None:
            continue
        target = spec.get("_target_") if hasattr(spec, "get") else None
        entry = registry.find_target(target) if target else None
        if entry is None or entry.kind != kind:
            raise ConfigError(
                f"active.{kind}s.{name}: _target_ {target!r} is not a registered {kind} plugin "
                f"(known: {', '.join(registry.names(kind))})"
            )
        try:
            out[name] = instantiate(spec, _convert_="all")
        except Exception as err:  # noqa: BLE001 - Hydra wraps constructor errors; show the cause
            cause = err.__cause__ or err
            raise ConfigError(f"active.{kind}s.{name}: {cause}") from err
    if not out:
        raise ConfigError(f"active.{kind}s is empty: list at least one {kind}")
    return out


def sweep_detector(cfg: DictConfig) -> Path | None:
    """The checkpoint of a finished job of ``active.detectors_from`` trained with this run's config, if any."""
    from pico_lab.reuse import find_reusable, job_checkpoint

    sources = [str(s) for s in cfg.active.get("detectors_from") or []]
    if not sources:
        return None
    train_config = OmegaConf.to_container(cfg, resolve=False)
    train_config.pop("active")
    train_config["task"] = "train"  # the job that trained it ran task=train with everything else equal
    ignore = list((cfg.get("reuse") or {}).get("ignore") or [])
    ckpt = job_checkpoint(find_reusable(OmegaConf.create(train_config), sources, ignore))
    if ckpt is not None:
        print(f"active: no ckpt given; using {_shown(ckpt, cfg)} (a finished job of active.detectors_from, same "
              "config)", flush=True)
    return ckpt


def _shown(path, cfg: DictConfig) -> str:
    """``path`` as written in reports: relative to ``paths.root_dir`` when inside it (no machine paths)."""
    path, root = Path(str(path)), Path(str(cfg.paths.root_dir))
    return path.relative_to(root).as_posix() if path.is_absolute() and path.is_relative_to(root) else str(path)


def passive_checkpoints(cfg: DictConfig) -> PassiveRows:
    """Passive rows: ``active.passive_models`` as given, then each ``active.passive_defaults`` model not named
    there from its finished job of this run's seed in ``active.detectors_from``; notes for those not found."""
    from pico_lab.reuse import sweep_checkpoints

    settings = cfg.active
    paths = {name: str(path) for name, path in (settings.passive_models or {}).items() if path}
    sources = [str(s) for s in settings.get("detectors_from") or []]
    own = _model_choice()  # the loop's own model has its passive row already (the passive policy)
    wanted = [str(m) for m in settings.get("passive_defaults") or [] if m not in paths and m != own]
    found = sweep_checkpoints(sources) if wanted else {}
    notes = []
    for model in wanted:
        ckpt = found.get((model, int(cfg.seed)))
        if ckpt is None:
            shown = ", ".join(_shown(source, cfg) for source in sources) or "(none)"
            notes.append(f"passive row {model}: no finished job of model={model}, seed={cfg.seed} with a "
                         f"checkpoint in active.detectors_from ({shown}); not run")
        else:
            paths[model] = str(ckpt)
    return PassiveRows(paths, notes)


def _model_choice() -> str | None:
    """This run's ``model=`` choice (Hydra's runtime choices), None outside a Hydra run."""
    from hydra.core.hydra_config import HydraConfig

    return HydraConfig.get().runtime.choices.get("model") if HydraConfig.initialized() else None


def _train_default(cfg: DictConfig, directory: Path) -> Path:
    """Fit the configured model with ``task=train`` into ``directory``; returns its last.ckpt."""
    from pico_lab.tasks.train import train

    train_cfg = copy.deepcopy(cfg)
    with open_dict(train_cfg):
        train_cfg.paths.output_dir = str(directory)
        train_cfg.ckpt = None
    directory.mkdir(parents=True, exist_ok=True)
    print(f"active: no ckpt given; training the default model ({cfg.model._target_}) into {directory}", flush=True)
    train(train_cfg)
    return directory / "checkpoints" / "last.ckpt"


def make_scorer(module, settings):
    from pico_lab.active.scorer import ModelScorer, autocast_from_precision

    config = module.hparams["config"]
    data = config.get("data", {})
    autocast = settings.autocast
    if autocast == "auto":
        autocast = autocast_from_precision((config.get("trainer") or {}).get("precision"))
    image_size = data.get("image_size", 224)
    reduction = settings.get("uncertainty") or {}
    return ModelScorer(
        module,
        image_size,
        data.get("mask_size", image_size),
        autocast,
        int(settings.batch_size),
        str(reduction.get("reduction", "top")),
        float(reduction.get("top_fraction", 0.1)),
    )


def load_detector(path: str, cfg: DictConfig | None):
    """The module of a checkpoint; with ``cfg``, checked against a ``model=`` given on the command line."""
    from pico_lab.models.loading import CheckpointError, load_module
    from pico_lab.tasks.predict import chosen_model

    try:
        return load_module(path, expect_model=chosen_model(cfg) if cfg is not None else None)
    except CheckpointError as err:
        raise ConfigError(str(err)) from err


def command_line() -> str:
    """The command line of this run (Hydra's task overrides)."""
    from hydra.core.hydra_config import HydraConfig

    overrides = list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []
    return " ".join(["python -m pico_lab", *overrides])


def torch_threads() -> int:
    import torch

    return torch.get_num_threads()


def git_commit(repo: Path | None = None) -> CodeVersion:
    """The code's commit (HEAD of the repository holding ``pico_lab``, whatever the working directory)
    with ``-dirty`` when files differ from it, and those files (``git status --porcelain`` lines).

    Run outputs (``outputs/``) do not count: reference runs are committed there and change while
    other runs go on. Untracked files do (a new plugin is code the run may have loaded)."""
    repo = repo or Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True, timeout=10
        ).stdout.strip()
        status = subprocess.run(
            ["git", "status", "--porcelain", "--", ".", ":(exclude)outputs"],
            cwd=repo,
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return CodeVersion("unknown", [])
    dirty = [line for line in status.splitlines() if line.strip()]
    return CodeVersion((head or "unknown") + ("-dirty" if head and dirty else ""), dirty)


def _env_lines(env_status: dict) -> list[str]:
    """One line per environment: its number of cases, or why it ran fewer than requested or none."""
    lines = []
    for name, status in env_status.items():
        if status.get("failure"):
            lines.append(f"{name}: not run: {status['failure']}")
        elif status.get("short"):
            lines.append(f"{name}: {status['short']}")
        else:
            lines.append(f"{name}: {status['cases']} cases")
    return lines


def _reference_line(reference: dict) -> str:
    """How the scores were standardised (``, scores standardised per category/rig (12 cell(s) with >= 5 starts)``)."""
    if not reference:
        return ""
    by = "/".join(reference["by"]) or "all"
    cells = len((reference.get("cells") or {}).get(by, {}))
    return f", scores standardised per {by} ({cells} cell(s) with >= {reference['min_cases']} starts)"


def calibrations_line(calibrations: dict) -> str:
    return "; ".join(
        f"{env}: {c['cases']} normal calibration cases (rigs {', '.join(c['rigs'])}), tau "
        + ", ".join(f"{k} {v:.4g}" for k, v in c["tau"].items())
        + f", FPR {c['false_positive_rate']}"
        + _reference_line(c.get("score_reference") or {})
        for env, c in calibrations.items()
    )


def validation_records(data: dict) -> list:
    """The validation split of the model's data (normal training objects held out of fitting)."""
    datamodule = instantiate(stored_config(data, "the model's data config", "data", ConfigError), _convert_="all")
    datamodule.setup("validate")
    return list(datamodule.val_records)


def reference_settings(settings) -> tuple[list[str], int]:
    """``active.score_reference``: the keys (``by``) and ``min_cases`` of the per-class-and-light standardisation."""
    from pico_lab.active.score_reference import KEYS, check_settings

    node = settings.get("score_reference") or {}
    try:
        return check_settings(node.get("by", list(KEYS)), node.get("min_cases", 5))
    except ValueError as err:
        raise ConfigError(str(err)) from err


def ceiling_settings(settings):
    """``active.ceiling`` (:class:`~pico_lab.active.ceiling.CeilingSettings`; absent in older runs: defaults)."""
    from pico_lab.active.ceiling import CeilingSettings

    node = settings.get("ceiling")
    try:
        return CeilingSettings.from_dict(OmegaConf.to_container(node, resolve=True) if node is not None else None)
    except (TypeError, ValueError) as err:
        raise ConfigError(str(err)) from err


def calibrate_and_run(env, policies, scorer, passive, calibration_cases, cases, settings, cfg, results_file,
                      prescan_file=None) -> EnvRun:
    """Calibration (passive pass, the pre-scan of every case, then every policy's own normal trajectories) and
    the hard cases."""

    from pico_lab.active.calibration import (
        decision_thresholds,
        normal_threshold,
        resolve_reduction,
        start_calibration,
        use_reduction,
    )
    from pico_lab.active.loop import LoopSettings
    from pico_lab.active.prescan import prescan_cases
    from pico_lab.active.score_reference import ScoreReference
    from plugins.policies.passive import PassivePolicy

    max_moves, fpr = int(settings.max_moves), float(settings.false_positive_rate)
    common = {"max_moves": max_moves, "max_failed_moves": int(settings.max_failed_moves),
              "coverage_target": float(settings.coverage_target)}
    unbounded = (math.inf,) * (max_moves + 1)
    from pico_lab.active.runner import run_policy

    print(f"active: {env.name}: calibration pass on {len(calibration_cases)} normal cases", flush=True)
    starts, passive_scores = run_policy(
        env, PassivePolicy(), "passive", scorer, calibration_cases,
        LoopSettings({}, unbounded, **common), int(cfg.seed), 0, passive or None,
    )
    rigs = sorted({c.rig for c in calibration_cases})
    by, min_cases = reference_settings(settings)
    done = [r for r in starts if r.failure is None and r.steps]
    reference = ScoreReference.fit([r.steps[0].score for r in done], [r.category for r in done],
                                   [r.rig for r in done], by, min_cases)
    for r in done:  # the passive pass ran on raw scores; its record shows them standardised like the rest
        step = r.steps[0]
        step.raw_score, step.score = step.score, reference.standardise(step.score, r.category, r.rig)
    common["reference"] = reference
    print(f"active: {env.name}: pre-scan of every candidate pose of {len(calibration_cases)} calibration and "
          f"{len(cases)} test cases", flush=True)
    prescans = prescan_cases(env, scorer, [*calibration_cases, *cases], reference, prescan_file)
    common["prescan"] = prescans
    try:
        reduction = resolve_reduction(str((settings.get("uncertainty") or {}).get("reduction", "top")))
    except ValueError as error:
        raise ConfigError(str(error)) from None
    scorer.reduction = reduction["chosen"]
    use_reduction(starts, reduction["chosen"])
    calibration = start_calibration(starts, float(settings.tau_quantile), fpr, rigs)
    calibration.reduction = reduction
    calibration.score_reference = reference.to_dict()
    categories, lights = [c.category for c in calibration_cases], [c.rig for c in calibration_cases]
    baseline_references = {name: ScoreReference.fit(scores, categories, lights, by, min_cases)
                           for name, scores in passive_scores.items()}
    baseline_thresholds = {
        name: normal_threshold([baseline_references[name].standardise(v, c, r)  # NaN (a failed case) stays NaN
                                for v, c, r in zip(scores, categories, lights)], fpr)
        for name, scores in passive_scores.items()
    }
    results, extra = {}, {}
    for name, policy in policies.items():
        policy.setup(calibration)
        normal, _ = run_policy(
            env, policy, name, scorer, calibration_cases, LoopSettings(calibration.tau, unbounded, **common),
            int(cfg.seed),
        )
        calibration.thresholds[name] = decision_thresholds(normal, max_moves, fpr)
        print(f"active: {env.name} / {name} on {len(cases)} cases", flush=True)
        res, scores = run_policy(
            env, policy, name, scorer, cases,
            LoopSettings(calibration.tau, tuple(calibration.thresholds[name]), **common),
            int(cfg.seed), int(settings.strip_cases), passive if name == "passive" else None, results_file,
        )
        results[name] = res
        for other, values in scores.items():
            calibration.thresholds[f"passive ({other})"] = [baseline_thresholds[other]] * (max_moves + 1)
            standardise = baseline_references[other].standardise
            extra[other] = [
                int(int(standardise(v, case.category, case.rig) > baseline_thresholds[other]) == case.label)
                for v, case in zip(values, cases) if math.isfinite(v)
            ]
    return EnvRun(calibration, results, extra, prescans)


def run_active(cfg: DictConfig) -> dict:
    """``task=active``: every policy on every environment's hard cases (the order of work: the module docstring)."""
    from pico_lab.active.env import EnvContext, EnvError
    from pico_lab.active.prescan import prescan_cost
    from pico_lab.active.records import PRESCAN_FILE, record_files
    from pico_lab.active.runner import prepare_calibration_cases, prepare_cases
    from pico_lab.reports.active_report import write_report

    settings = cfg.get("active")
    if settings is None:
        raise ConfigError("task=active needs the active.* settings: run python -m pico_lab +experiment=active")
    wall = time.perf_counter()
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    commit, dirty = git_commit()  # at the start: the code this run executes
    out = output_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    data = data_config(cfg)
    validation = validation_records(data)
    envs = instantiate_plugins(settings.envs, "env")
    policies = instantiate_plugins(settings.policies, "policy")

    # 2. cases from ground truth, before any model exists. An environment that cannot make the
    # requested cases runs the balanced part of those it made (recorded); one that makes none, or
    # cannot be set up, is recorded as failed and the run goes on with the others.
    cases, calibration_cases, env_status, notes = {}, {}, {}, []
    trained_poses: dict[str, dict[str, bool]] = {}
    requested = int(settings.num_cases)
    calibration_settings = settings.calibration
    reference_settings(settings)  # a bad active.score_reference fails before cases or the model are made
    ceiling = ceiling_settings(settings)  # and a bad active.ceiling
    if int(calibration_settings.seed) == int(settings.case_seed):
        raise ConfigError(
            f"active.calibration.seed={calibration_settings.seed} equals active.case_seed: the calibration objects "
            "would be test objects; pick another seed"
        )
    try:
        for name, env in list(envs.items()):
            try:
                env.setup(EnvContext(data=data, data_dir=str(cfg.paths.data_dir), validation=validation))
                env_cases, payload = prepare_cases(
                    env,
                    requested,
                    int(settings.case_seed),
                    Path(settings.cases_dir) if settings.cases_dir else None,
                )
            except EnvError as err:
                env.close()
                del envs[name]
                env_status[name] = {"requested": requested, "cases": 0, "failure": str(err)}
                notes.append(f"{name}: not run: {err}")
                print(f"active: environment {name} not run: {err}", flush=True)
                continue
            calibration_cases[name], cal_payload = prepare_calibration_cases(
                env,
                int(calibration_settings.num_cases),
                int(calibration_settings.seed),
                list(calibration_settings.rigs) if calibration_settings.get("rigs") else None,
                Path(settings.cases_dir) if settings.cases_dir else None,
            )
            (out / f"calibration_cases_{name}.json").write_text(json.dumps(cal_payload, indent=1))
            cases[name] = env_cases
            trained_poses[name] = {pose.key: env.trained_pose(pose) for pose in env.candidates()}
            (out / f"cases_{name}.json").write_text(json.dumps(payload, indent=1))
            short = payload["generator_stats"].get("short")
            env_status[name] = {"requested": requested, "cases": len(env_cases), "short": short}
            if short:
                notes.append(f"{name}: {short}")
    except ValueError as err:
        for env in envs.values():
            env.close()
        raise ConfigError(str(err)) from err
    if not envs:
        raise ConfigError("no environment of active.envs could make any case: " + "; ".join(notes))

    # 3. the model: ckpt=, else the finished sweep job of the same config, else trained here
    ckpt = cfg.get("ckpt") or sweep_detector(cfg) or _train_default(cfg, out / "train")
    module = load_detector(str(ckpt), cfg)
    scorer = make_scorer(module, settings)
    passive_paths, missing = passive_checkpoints(cfg)
    notes += missing
    passive = {name: make_scorer(load_detector(str(path), None), settings) for name, path in passive_paths.items()}

    # 4 + 5. per environment: calibration on normal trajectories, then the hard cases
    results: dict = {}
    extra: dict = {}
    calibrations: dict = {}
    results_files, prescan_files = record_files(out), record_files(out, PRESCAN_FILE)
    results_file, prescan_file = results_files.plain, prescan_files.plain  # this run appends to the plain files
    for path in (*results_files, *prescan_files):
        path.unlink(missing_ok=True)
    timings: dict = {}
    prescans: dict = {}
    try:
        for env_name, env in envs.items():
            start = time.perf_counter()
            run = calibrate_and_run(
                env, policies, scorer, passive, calibration_cases[env_name], cases[env_name], settings, cfg,
                results_file, prescan_file,
            )
            calibration, prescans[env_name] = run.calibration, run.prescans
            calibrations[env_name] = calibration.to_dict()
            results[env_name], extra[env_name] = run.results, run.passive_outcomes
            timings[env_name] = round(time.perf_counter() - start, 1)
            tau = ", ".join(f"{k} {v:.4g}" for k, v in calibration.tau.items())
            print(f"active: {env_name}: tau {tau} (q{settings.tau_quantile} of {calibration.cases} calibration "
                  f"starts), thresholds {calibration.thresholds}", flush=True)
    finally:
        for env in envs.values():
            env.close()
    (out / "calibration.json").write_text(json.dumps(calibrations, indent=2))

    # 6. report
    metrics = write_report(
        out,
        results,
        extra,
        calibrations,
        int(settings.max_moves),
        int(settings.strip_cases),
        caption=str(settings.caption),
        notes=notes,
        prescans=prescans,
        ceiling_settings=ceiling,
        trained_poses=trained_poses,
    )
    metrics["envs"] = env_status
    metrics["trained_poses"] = trained_poses  # env -> pose key -> shown by training images (active_views.*)
    metrics["prescan"] = {name: prescan_cost(scans.values()).to_dict() for name, scans in prescans.items()}
    metrics["run"] = {
        "ckpt": _shown(ckpt, cfg),
        "passive_models": {name: _shown(path, cfg) for name, path in passive_paths.items()},
        "commit": commit,
        "dirty": dirty,
        "started": started,
        "machine": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "policy_seconds": timings,
        "wall_seconds": round(time.perf_counter() - wall, 1),
        "num_cases": requested,
    }
    metrics["run"]["command"] = command_line()
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    changed = f" ({len(dirty)} changed file(s): {', '.join(d.strip() for d in dirty[:10])})" if dirty else ""
    (out / "run.md").write_text(
        f"# Active evaluation run\n\n- command: `{metrics['run']['command']}`\n"
        f"- commit (at the start): {commit}{changed}\n- started: {started}\n"
        f"- machine: {metrics['run']['machine']} ({metrics['run']['processor']}, {torch_threads()} torch threads)\n"
        f"- wall time: {metrics['run']['wall_seconds']} s (per policy: {timings})\n- checkpoint: {_shown(ckpt, cfg)}\n"
        + "".join(f"- passive row {name}: {_shown(path, cfg)}\n" for name, path in passive_paths.items())
        + f"- calibration: {calibrations_line(calibrations)}\n"
        + "".join(f"- {line}\n" for line in _env_lines(env_status))
        + "".join(f"- pre-scan {name}: {c['images']} images of {c['cases']} cases in {c['seconds']} s\n"
                  for name, c in metrics["prescan"].items())
        + ("- **INVALID**: visited views above their pre-scan maximum (metrics.json ceiling)\n"
           if metrics["invalid"] else "")
    )
    failures = sum(r.failure is not None for by in results.values() for rs in by.values() for r in rs)
    print((out / "active.md").read_text())
    failed_envs = [name for name, status in env_status.items() if status.get("failure")]
    print(
        f"active: {failures} failed case episode(s), {len(failed_envs)} environment(s) not run {failed_envs}, "
        f"{sum(bool(status.get('short')) for status in env_status.values())} with fewer cases than requested; "
        f"outputs in {out} ({metrics['run']['wall_seconds']} s)"
        + ("; INVALID RUN: pre-scan violations (metrics.json ceiling)" if metrics["invalid"] else "")
    )
    return metrics


def run_active_survey(cfg: DictConfig) -> dict:
    """``task=active_survey``: the lighting survey of the active cell (:mod:`pico_lab.active.survey`), from ground
    truth before any model."""
    from pico_lab.active.survey import SurveyError, run_survey

    settings = cfg.get("survey")
    if settings is None:
        raise ConfigError(
            "task=active_survey needs the survey.* settings: run python -m pico_lab +experiment=active_survey"
        )
    node = OmegaConf.to_container(settings, resolve=True)
    data = OmegaConf.to_container(cfg.data, resolve=True)
    try:
        return run_survey(
            data["sim"], data.get("data_dir") or cfg.paths.data_dir, node["env"], node["out_dir"], node.get("lights"),
            node.get("categories"), node.get("objects_per_category"), node.get("rule"),
            bool(node.get("split_shadows", True)), command_line(), git_commit()[0],
        )
    except (SurveyError, ValueError) as err:
        raise ConfigError(str(err)) from err
