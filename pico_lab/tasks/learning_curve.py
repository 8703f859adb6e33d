"""``task=learning_curve``: test metrics and validation loss of one model at several step budgets, from one run.

The schedule is warm-up / stable / decay (:func:`pico_lab.models.schedules.warmup_stable_decay`): before its
decay the learning rate at a step does not depend on where the run stops, and the warm-up and the loss
ramps are fractions of the longest budget (``module.schedule_steps``), the same for every point. So one
*main* run at constant lr is cut at ``B - decay_fraction x B`` for each budget B, and a short *branch* from
that checkpoint decays to B; each branch is then a complete B-step run, validated (threshold, validation
loss) and tested. Main segments run in budget order, so the small budgets are ready first; every finished
piece is kept (``main/checkpoints/step_NNNNN.ckpt``, ``steps_NNNNN/metrics.json``) and a rerun with the same
``paths.output_dir`` (``hydra.sweep.dir``) goes on from there. Outputs: ``learning_curve.{csv,md,png}``.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from pathlib import Path

import lightning as L
import pandas as pd
import torch
from hydra.utils import get_method, instantiate
from omegaconf import DictConfig, OmegaConf

from pico_lab.models.schedules import fraction_to_steps, warmup_stable_decay
from pico_lab.registry import register
from pico_lab.tasks.common import ConfigError, build_module, build_trainer, output_dir

log = logging.getLogger(__name__)

METRICS = ("O-AUROC", "I-AUROC", "AUPRO")


def branch_start(budget: int, decay_fraction: float) -> int:
    """The main run's step at which the branch of ``budget`` leaves it (its decay phase begins)."""
    return budget - fraction_to_steps(decay_fraction, budget)


def _checked(cfg: DictConfig) -> tuple[list[int], float]:
    budgets = sorted({int(b) for b in cfg.learning_curve.budgets})
    if not budgets or budgets[0] < 1:
        raise ConfigError(
            f"learning_curve.budgets must be positive step counts, got {list(cfg.learning_curve.budgets)}"
        )
    scheduler = cfg.get("scheduler")
    if not scheduler or get_method(scheduler._target_) is not warmup_stable_decay:
        raise ConfigError(
            "task=learning_curve needs scheduler._target_=pico_lab.models.schedules.warmup_stable_decay (a schedule "
            f"whose value before its decay does not depend on the horizon), got {scheduler and scheduler._target_}"
        )
    if scheduler.get("total_steps") is not None or scheduler.get("stop_step") is not None:
        raise ConfigError(
            "task=learning_curve sets scheduler.total_steps and scheduler.stop_step itself; leave them null"
        )
    return budgets, float(scheduler.decay_fraction)


def _segment_cfg(cfg: DictConfig, directory: Path, max_steps: int, stop_step: int, horizon: int) -> DictConfig:
    seg = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))
    OmegaConf.update(seg, "paths.output_dir", str(directory))
    OmegaConf.update(seg, "trainer.max_steps", int(max_steps))
    OmegaConf.update(seg, "trainer.max_epochs", -1)
    OmegaConf.update(seg, "trainer.limit_val_batches", 0)  # validation once, at the end of each branch
    OmegaConf.update(seg, "module.schedule_steps", int(horizon))
    OmegaConf.update(seg, "scheduler.stop_step", int(stop_step))
    return seg


def _checkpoint_step(path: Path) -> int:
    return int(torch.load(path, map_location="cpu", weights_only=True, mmap=True)["global_step"])


def _fit(seg: DictConfig, ckpt: Path | None, save_to: Path) -> float:
    """Train ``seg`` (from ``ckpt``) to its ``trainer.max_steps``; save the result; the seconds it took."""
    start = time.perf_counter()
    L.seed_everything(seg.seed, workers=True)
    datamodule = instantiate(seg.data, _convert_="all")
    module = build_module(seg)
    trainer = build_trainer(seg)
    trainer.fit(module, datamodule=datamodule, ckpt_path=str(ckpt) if ckpt else None, weights_only=True)
    save_to.parent.mkdir(parents=True, exist_ok=True)
    trainer.save_checkpoint(save_to, weights_only=False)  # optimiser and loop state: the next segment resumes it
    return time.perf_counter() - start


def _validate_and_test(seg: DictConfig, ckpt: Path) -> tuple[float, float, dict]:
    """Validation (threshold, ``val/loss``) and test of a branch's weights; (val loss, seconds, metrics)."""
    start = time.perf_counter()
    OmegaConf.update(seg, "trainer.limit_val_batches", None)
    L.seed_everything(seg.seed, workers=True)
    datamodule = instantiate(seg.data, _convert_="all")
    module = build_module(seg)
    module.load_state_dict(torch.load(ckpt, map_location="cpu", weights_only=True)["state_dict"])
    module.model.set_schedule_steps(int(seg.module.schedule_steps))
    trainer = build_trainer(seg)
    results = trainer.validate(module, datamodule=datamodule, verbose=False)
    val_loss = float(results[0].get("val/loss", float("nan"))) if results else float("nan")
    trainer.save_checkpoint(ckpt, weights_only=False)  # with the validation threshold, as task=train's last.ckpt
    trainer.test(module, datamodule=datamodule, verbose=False)
    metrics = json.loads((Path(seg.paths.output_dir) / "metrics.json").read_text())
    return val_loss, time.perf_counter() - start, metrics


def curve_frame(points: list[dict]) -> pd.DataFrame:
    frame = pd.DataFrame(points).sort_values("steps")
    return frame[["steps", *METRICS, "val_loss", "train_s", "test_s"]].reset_index(drop=True)


def write_curve(frame: pd.DataFrame, directory: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frame.to_csv(directory / "learning_curve.csv", index=False)
    shown = frame.copy()
    for m in METRICS:
        shown[m] = (100 * shown[m]).round(1)
    shown["val_loss"] = shown["val_loss"].round(4)
    shown["train_s"], shown["test_s"] = shown["train_s"].round(0), shown["test_s"].round(0)
    shown = shown.rename(columns={"train_s": "train s (main + branch)", "test_s": "validate + test s"})
    (directory / "learning_curve.md").write_text(f"# {title}\n\n" + shown.to_markdown(index=False) + "\n")
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.4))
    for m in METRICS:
        left.plot(frame["steps"], 100 * frame[m], marker="o", label=m)
    right.plot(frame["steps"], frame["val_loss"], marker="o", color="k")
    for ax, label in ((left, "test metric (%)"), (right, "validation loss")):
        ax.set_xscale("log", base=2)
        ax.set_xticks(frame["steps"], [str(s) for s in frame["steps"]])
        ax.set_xlabel("optimiser steps (16 images each)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    left.legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(directory / "learning_curve.png", dpi=120)
    plt.close(fig)


def model_name(cfg: DictConfig) -> str:
    """The ``model=`` choice (``dinomaly``) when Hydra runs the task, else the model class."""
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():
        choice = HydraConfig.get().runtime.choices.get("model")
        if choice:
            return str(choice)
    return cfg.model._target_.rsplit(".", 1)[-1]


@register("task", "learning_curve")
def learning_curve(cfg: DictConfig) -> dict:
    """Main run + one decayed branch per budget; ``learning_curve.{csv,md,png}`` in the output directory."""
    budgets, decay_fraction = _checked(cfg)
    horizon = budgets[-1]
    out = output_dir(cfg)
    main_dir = out / "main"
    points, main_seconds, previous = [], 0.0, None  # previous: (step, checkpoint) the main run is at
    for budget in budgets:
        start = branch_start(budget, decay_fraction)
        main_ckpt = main_dir / "checkpoints" / f"step_{start:05d}.ckpt"
        timing = main_dir / f"step_{start:05d}.json"
        if not main_ckpt.is_file():
            ckpt = previous[1] if previous else None
            last = main_dir / "checkpoints" / "last.ckpt"  # a main segment killed midway goes on from there
            if last.is_file() and (previous[0] if previous else 0) < _checkpoint_step(last) <= start:
                ckpt = last
            log.info("learning curve: main run to step %d (from %s)", start, ckpt or "scratch")
            seconds = _fit(_segment_cfg(cfg, main_dir, start, horizon, horizon), ckpt, main_ckpt)
            timing.write_text(json.dumps({"seconds": seconds}))
        main_seconds += json.loads(timing.read_text())["seconds"] if timing.is_file() else float("nan")
        previous = (start, main_ckpt)
        point_dir = out / f"steps_{budget:05d}"
        point_file = point_dir / "point.json"
        if not point_file.is_file():
            seg = _segment_cfg(cfg, point_dir, budget, budget, horizon)
            log.info("learning curve: branch %d -> %d (decay), then validate and test", start, budget)
            branch_ckpt = point_dir / "checkpoints" / "last.ckpt"
            branch_seconds = 0.0
            if start < budget:
                branch_seconds = _fit(seg, main_ckpt, branch_ckpt)
            else:  # decay_fraction 0: the main run's checkpoint is the point
                branch_ckpt.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(main_ckpt, branch_ckpt)
            val_loss, test_seconds, metrics = _validate_and_test(seg, branch_ckpt)
            shutil.rmtree(point_dir / "predictions", ignore_errors=True)  # ~0.5 GB per point; metrics stay
            point = {"steps": budget, **{m: metrics["mean"][m] for m in METRICS}, "val_loss": val_loss,
                     "train_s": main_seconds + branch_seconds, "test_s": test_seconds, "branch_s": branch_seconds}
            point_file.write_text(json.dumps(point, indent=2))
        points.append(json.loads(point_file.read_text()))
        frame = curve_frame(points)
        name = model_name(cfg)
        write_curve(frame, out, f"Learning curve: {name}, {cfg.protocol_name} optimiser, WSD schedule")
        log.info("learning curve so far:\n%s", frame.to_string(index=False))
    return {"points": points}
