"""``task=active`` (``python -m pico_lab +experiment=active``): the closed-loop evaluation of issue #8.

Order of work, so that nothing about the cases can depend on the model:

1. the data config the model was (or will be) trained on: the checkpoint's (``ckpt=PATH``) or ``cfg.data``;
2. every environment of ``active.envs`` generates (or reads from its cache) its hard cases from
   ground truth only, and ``cases_<env>.json`` is written to the run dir; one that cannot make
   ``active.num_cases`` runs the balanced part of those it made, one that makes none (or cannot be
   set up) is not run — both recorded (``metrics.json`` ``envs``, notes in ``active.md``, ``run.md``)
   while the run goes on with the others;
3. the model: ``ckpt=PATH`` (checked against ``model=`` when given on the command line), or the
   default trained first by ``task=train`` into ``<run>/train/``;
4. calibration on the validation split (normal training objects held out of fitting): tau, the
   decision threshold (the checkpoint's), the prior of U per (view, light) -> ``calibration.json``;
5. every policy of ``active.policies`` on every environment's cases (Algorithm 1), the passive
   baselines of ``active.passive_models`` at the starting views;
6. ``active.{md,csv,tex}``, ``active_tests.*``, ``fig6a_uncertainty.png``, ``fig6b_accuracy.png``,
   ``strips/``, ``results.jsonl``, ``metrics.json``.
"""

from __future__ import annotations

import copy
import json
import logging
import math
import platform
import subprocess
import time
from pathlib import Path

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf, open_dict

from pico_lab import registry
from pico_lab.registry import register
from pico_lab.tasks.common import ConfigError, output_dir

log = logging.getLogger(__name__)


def _targets(node) -> list[str]:
    if isinstance(node, dict):
        return ([node["_target_"]] if "_target_" in node else []) + [t for v in node.values() for t in _targets(v)]
    if isinstance(node, list):
        return [t for v in node for t in _targets(v)]
    return []


def _data_config(cfg: DictConfig) -> dict:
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
        return config["data"]
    return OmegaConf.to_container(cfg.data, resolve=True)


def _instantiate_plugins(node, kind: str) -> dict:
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


def _scorer(module, settings):
    from pico_lab.active.scorer import ModelScorer, autocast_from_precision

    config = module.hparams["config"]
    data = config.get("data", {})
    autocast = settings.autocast
    if autocast == "auto":
        autocast = autocast_from_precision((config.get("trainer") or {}).get("precision"))
    image_size = data.get("image_size", 224)
    return ModelScorer(module, image_size, data.get("mask_size", image_size), autocast, int(settings.batch_size))


def _load(path: str, cfg: DictConfig | None):
    """The module of a checkpoint; with ``cfg``, checked against a ``model=`` given on the command line."""
    from pico_lab.models.loading import CheckpointError, load_module
    from pico_lab.tasks.predict import chosen_model

    try:
        return load_module(path, expect_model=chosen_model(cfg) if cfg is not None else None)
    except CheckpointError as err:
        raise ConfigError(str(err)) from err


def _command() -> str:
    """The command line of this run (Hydra's task overrides)."""
    from hydra.core.hydra_config import HydraConfig

    overrides = list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []
    return " ".join(["python -m pico_lab", *overrides])


def torch_threads() -> int:
    import torch

    return torch.get_num_threads()


def _git_commit(repo: Path | None = None) -> tuple[str, list[str]]:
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
        return "unknown", []
    dirty = [line for line in status.splitlines() if line.strip()]
    return (head or "unknown") + ("-dirty" if head and dirty else ""), dirty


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


@register("task", "active")
def active(cfg: DictConfig) -> dict:
    """Closed-loop evaluation of every policy on every environment's hard cases (see module docstring)."""
    from pico_lab.active.calibration import calibrate
    from pico_lab.active.env import EnvContext, EnvError
    from pico_lab.active.loop import LoopSettings
    from pico_lab.active.report import write_report
    from pico_lab.active.runner import prepare_cases, run_policy

    settings = cfg.get("active")
    if settings is None:
        raise ConfigError("task=active needs the active.* settings: run python -m pico_lab +experiment=active")
    wall = time.perf_counter()
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    commit, dirty = _git_commit()  # at the start: the code this run executes
    out = output_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    data = _data_config(cfg)
    envs = _instantiate_plugins(settings.envs, "env")
    policies = _instantiate_plugins(settings.policies, "policy")

    # 2. cases from ground truth, before any model exists. An environment that cannot make the
    # requested cases runs the balanced part of those it made (recorded); one that makes none, or
    # cannot be set up, is recorded as failed and the run goes on with the others.
    cases, env_status, notes = {}, {}, []
    requested = int(settings.num_cases)
    try:
        for name, env in list(envs.items()):
            try:
                env.setup(EnvContext(data=data, data_dir=str(cfg.paths.data_dir)))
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
            cases[name] = env_cases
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

    # 3. the model
    ckpt = cfg.get("ckpt") or _train_default(cfg, out / "train")
    module = _load(str(ckpt), cfg)
    scorer = _scorer(module, settings)
    passive = {}
    for name, path in (settings.passive_models or {}).items():
        other = _load(str(path), None) if path else None  # baselines are other models by design
        if other is None:
            continue
        threshold = float(other.image_threshold)
        if not math.isfinite(threshold):
            raise ConfigError(
                f"active.passive_models.{name}: {path} has no validation threshold (image_threshold "
                "is NaN); retrain it with task=train"
            )
        passive[name] = (_scorer(other, settings), threshold)

    # 4. calibration on the validation split (normal data only)
    from pico_lab.models.loading import CheckpointError, check_targets

    data_cfg = module.hparams["config"]["data"]
    try:
        check_targets(data_cfg, f"checkpoint {ckpt} (data)")
    except CheckpointError as err:
        raise ConfigError(str(err)) from err
    datamodule = instantiate(OmegaConf.create(data_cfg), _convert_="all")
    datamodule.setup("validate")
    calibration = calibrate(
        scorer,
        list(datamodule.val_records),
        float(settings.tau_quantile),
        float(module.image_threshold),
        float(module.threshold_quantile),
    )
    (out / "calibration.json").write_text(json.dumps(calibration.to_dict(), indent=2))
    print(
        f"active: tau = {calibration.tau:.5g} (q{settings.tau_quantile} of U over {calibration.num_images} "
        f"validation images), threshold = {calibration.threshold:.5g} ({calibration.threshold_source})",
        flush=True,
    )
    loop = LoopSettings(
        calibration.tau,
        calibration.threshold,
        int(settings.max_moves),
        str(settings.decision_rule),
        int(settings.max_failed_moves),
    )

    # 5. every policy on every environment
    results: dict = {}
    extra: dict = {}
    results_file = out / "results.jsonl"
    results_file.unlink(missing_ok=True)
    timings: dict = {}
    try:
        for env_name, env in envs.items():
            results[env_name], extra[env_name] = {}, {}
            for policy_name, policy in policies.items():
                policy.setup(calibration)
                start = time.perf_counter()
                print(f"active: {env_name} / {policy_name} on {len(cases[env_name])} cases", flush=True)
                res, more = run_policy(
                    env,
                    policy,
                    policy_name,
                    scorer,
                    cases[env_name],
                    loop,
                    int(cfg.seed),
                    int(settings.strip_cases),
                    passive if policy_name == "passive" else None,
                    results_file,
                )
                results[env_name][policy_name] = res
                extra[env_name].update(more)
                timings[f"{env_name}/{policy_name}"] = round(time.perf_counter() - start, 1)
    finally:
        for env in envs.values():
            env.close()

    # 6. report
    metrics = write_report(
        out,
        results,
        extra,
        calibration.to_dict(),
        loop.max_moves,
        loop.rule,
        int(settings.strip_cases),
        caption=str(settings.caption),
        notes=notes,
    )
    metrics["envs"] = env_status
    metrics["run"] = {
        "ckpt": str(ckpt),
        "commit": commit,
        "dirty": dirty,
        "started": started,
        "machine": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "policy_seconds": timings,
        "wall_seconds": round(time.perf_counter() - wall, 1),
        "num_cases": requested,
    }
    metrics["run"]["command"] = _command()
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    changed = f" ({len(dirty)} changed file(s): {', '.join(d.strip() for d in dirty[:10])})" if dirty else ""
    (out / "run.md").write_text(
        f"# Active evaluation run\n\n- command: `{metrics['run']['command']}`\n"
        f"- commit (at the start): {commit}{changed}\n- started: {started}\n"
        f"- machine: {metrics['run']['machine']} ({metrics['run']['processor']}, {torch_threads()} torch threads)\n"
        f"- wall time: {metrics['run']['wall_seconds']} s (per policy: {timings})\n- checkpoint: {ckpt}\n"
        f"- tau = {calibration.tau:.6g} (q{settings.tau_quantile} of U on {calibration.num_images} validation images), "
        f"threshold = {calibration.threshold:.6g} ({calibration.threshold_source})\n"
        + "".join(f"- {line}\n" for line in _env_lines(env_status))
    )
    failures = sum(r.failure is not None for by in results.values() for rs in by.values() for r in rs)
    print((out / "active.md").read_text())
    failed_envs = [name for name, status in env_status.items() if status.get("failure")]
    print(
        f"active: {failures} failed case episode(s), {len(failed_envs)} environment(s) not run {failed_envs}, "
        f"{sum(bool(status.get('short')) for status in env_status.values())} with fewer cases than requested; "
        f"outputs in {out} ({metrics['run']['wall_seconds']} s)"
    )
    return metrics
