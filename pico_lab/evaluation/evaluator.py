"""The evaluator: a Lightning callback that saves every test prediction and writes the metrics.

During testing it streams each batch's outputs (``anomaly_map``, ``mask``, ``pred_score``,
``uncertainty``, ``label``, ``object_label`` and the string fields) to
``<output_dir>/predictions/`` (format: :mod:`pico_lab.evaluation.predictions`) — maps as float16
on disk, never all in RAM. At the end it computes every metric of
:func:`~pico_lab.metrics.suite.m2ad_suite` per class and as the class mean from those files and
writes ``metrics.json`` plus ``metrics_per_class.csv`` / ``.md`` into ``output_dir``; where the
datamodule knows each NG object's defect type (PiCo-Sim's manifest), also O-AUROC / I-AUROC / AUPRO
per defect type (``per_defect_type``, :func:`~pico_lab.evaluation.evaluate.evaluate_defect_types`; the
types travel in ``predictions/meta.json``). Where the datamodule trains under some lights and holds others
out (its ``illumination_split()``), the same metrics per condition and per light as well
(``in_distribution``, ``shifted``, ``per_illumination``: the schema in :mod:`pico_lab.evaluation.evaluate`;
the split travels in ``meta.json`` too, so ``task=report`` recomputes every block from the predictions).
Raw scores go in unchanged (no sigmoid anywhere). Decision metrics (accuracy, TPR, TNR) use the
module's ``image_threshold`` (fixed on validation) when it is finite.

Under DDP each rank writes ``predictions/shards/rank<r>/``; rank 0 merges them (dropping the
distributed sampler's duplicates), computes and writes the metrics, and broadcasts them, so every
rank's ``metrics`` is the same. This needs ``output_dir`` on a file system all ranks share (the
case for one machine, and for Lightning's Hydra launcher, which gives every rank the same run dir).
"""

from __future__ import annotations

import json
import logging
import math
import shutil
from dataclasses import asdict
from pathlib import Path

import lightning as L
import torch

from pico_lab.errors import StorageError
from pico_lab.evaluation.evaluate import check_illumination_split, evaluate_predictions
from pico_lab.evaluation.predictions import PredictionWriter, load_predictions, merge_shards
from pico_lab.evaluation.smoothing import gaussian_smooth
from pico_lab.evaluation.tables import write_tables
from pico_lab.memory import return_freed_memory
from pico_lab.metrics.settings import EvaluationSettings

log = logging.getLogger(__name__)
PREDICTIONS_DIR = "predictions"


class Evaluator(L.Callback):
    """Save test predictions and write ``metrics.json`` + per-class tables in ``output_dir``.

    ``sigma`` > 0 smooths maps with a Gaussian before scoring (off by default: models already
    smooth); ``map_dtype`` is how maps are stored (float16 by default); every other keyword is a field of
    :class:`~pico_lab.metrics.settings.EvaluationSettings` (an unknown key or a wrong type is one
    :class:`~pico_lab.errors.ConfigError` line). ``figures``: whether the run's qualitative grid and ROC curves
    are drawn from the predictions; the evaluator only scores, the task adds the callback that draws them
    (:class:`~pico_lab.reports.run_figures.RunFigures`).
    """

    def __init__(
        self,
        output_dir: str,
        sigma: float = 0.0,
        map_dtype: str = "float16",
        figures: bool = True,
        **settings: object,
    ) -> None:
        self.output_dir = Path(output_dir)
        self.figures = figures
        self.sigma = float(sigma)
        self.map_dtype = map_dtype
        self.settings = EvaluationSettings.from_mapping(settings, "callbacks.evaluator")
        self.metrics: dict = {}
        self._writer: PredictionWriter | None = None

    @property
    def predictions_dir(self) -> Path:
        return self.output_dir / PREDICTIONS_DIR

    def _shard_dir(self, rank: int) -> Path:
        return self.predictions_dir / "shards" / f"rank{rank}"

    def on_test_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.metrics = {}
        self._read_illumination_split(trainer)  # a malformed split is one line before the test pass, not after
        if trainer.is_global_zero and self.predictions_dir.exists():
            shutil.rmtree(self.predictions_dir)  # a second trainer.test() in the same run replaces the first
        trainer.strategy.barrier("evaluator-start")
        target = self.predictions_dir if trainer.world_size == 1 else self._shard_dir(trainer.global_rank)
        self._writer = PredictionWriter(target, map_dtype=self.map_dtype)

    def on_test_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
        if not isinstance(outputs, dict):
            raise TypeError(f"the evaluator needs test_step to return a dict of outputs, got {type(outputs).__name__}")
        if self.sigma > 0:
            maps = outputs["anomaly_map"]
            maps = maps.detach().cpu().float().numpy() if isinstance(maps, torch.Tensor) else maps
            outputs = {**outputs, "anomaly_map": gaussian_smooth(maps[:, 0] if maps.ndim == 4 else maps, self.sigma)}
        self._writer.append(outputs)

    @staticmethod
    def _data_root(trainer: L.Trainer) -> str | None:
        """The data module's root, absolute (predictions store image paths relative to it)."""
        root = getattr(getattr(trainer, "datamodule", None), "root", None)
        return str(Path(root).resolve()) if root else None

    def on_test_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        threshold = self._threshold(pl_module)
        meta = {"image_threshold": threshold, "evaluator_sigma": self.sigma, "settings": asdict(self.settings),
                "data_root": self._data_root(trainer)}
        types = self._read_defect_types(trainer)
        if types:  # kept with the predictions, so task=report recomputes the per-type block from them alone
            meta["defect_types"] = [[c, o, t] for (c, o), t in sorted(types.items())]
        split = self._read_illumination_split(trainer)
        if split:  # likewise: the in-distribution / shifted / per-light blocks come from the predictions alone
            meta["illumination_split"] = split
        self._writer.close(meta)
        self._writer = None
        return_freed_memory()  # the test loop's freed activations go back before the metrics read the maps
        if trainer.world_size == 1:
            self.metrics = self._evaluate(1, threshold)
        else:
            trainer.strategy.barrier("evaluator-written")
            outcome: tuple[str, object] = ("ok", None)
            if trainer.is_global_zero:
                try:
                    outcome = ("ok", self._evaluate(trainer.world_size, threshold))
                except Exception as err:  # re-raised on every rank below, so no rank waits forever
                    outcome = ("error", f"{type(err).__name__}: {err}")
            status, payload = trainer.strategy.broadcast(outcome, src=0)
            if status == "error":
                raise RuntimeError(f"evaluation failed on rank 0: {payload}")
            self.metrics = payload
        for key, value in self.metrics["mean"].items():
            if value is not None:
                # identical on every rank (broadcast above), so the cross-rank mean changes nothing
                pl_module.log(f"test/{key}", float(value), sync_dist=trainer.world_size > 1)

    def on_exception(self, trainer: L.Trainer, pl_module: L.LightningModule, exception: BaseException) -> None:
        if self._writer is not None:
            self._writer.discard()
            self._writer = None

    @staticmethod
    def _read_defect_types(trainer: L.Trainer) -> dict | None:
        """The datamodule's {(class, object): defect type}, where its data set records one (PiCo-Sim)."""
        read = getattr(getattr(trainer, "datamodule", None), "defect_types", None)
        return read() if callable(read) else None

    @staticmethod
    def _read_illumination_split(trainer: L.Trainer) -> dict[str, list[str]] | None:
        """The datamodule's {"train": [lights], "heldout": [lights]}, where it holds lights out of training."""
        read = getattr(getattr(trainer, "datamodule", None), "illumination_split", None)
        split = read() if callable(read) else None
        if split is None:
            return None
        return check_illumination_split(split, f"{type(trainer.datamodule).__name__}.illumination_split()")

    @staticmethod
    def _threshold(pl_module: L.LightningModule) -> float | None:
        buffer = getattr(pl_module, "image_threshold", None)
        if buffer is None:
            return None
        value = float(torch.as_tensor(buffer).float().item())
        if not math.isfinite(value):
            log.warning(
                "no image threshold: the validation split gave no scores (no validation images? data.val_fraction, "
                "data.on_error=skip); decision metrics (accuracy, TPR, TNR) are null, ranking metrics are unaffected"
            )
            return None
        return value

    def _evaluate(self, world_size: int, threshold: float | None) -> dict:
        if world_size > 1:
            shards = [self._shard_dir(r) for r in range(world_size)]
            absent = [str(s) for s in shards if not s.is_dir()]
            if absent:
                raise FileNotFoundError(
                    f"prediction shards {absent} not found: under DDP all ranks must share output_dir {self.output_dir}"
                )
            dropped = merge_shards(shards, self.predictions_dir)
            shutil.rmtree(self.predictions_dir / "shards", ignore_errors=True)
            log.info("merged %d prediction shards (%d duplicate images dropped)", world_size, dropped)
        metrics = evaluate_predictions(load_predictions(self.predictions_dir), self.settings, threshold)
        metrics["predictions"] = PREDICTIONS_DIR
        metrics["evaluator_sigma"] = self.sigma
        path = self.output_dir / "metrics.json"
        try:
            self.output_dir.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(metrics, indent=2))
            write_tables(metrics, self.output_dir)
        except OSError as err:
            path.unlink(missing_ok=True)  # a truncated metrics.json would mark the job finished to a sweep re-run
            raise StorageError.of(err.filename or path, err) from err
        return metrics
