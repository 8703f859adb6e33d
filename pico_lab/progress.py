"""Progress a person can follow in a terminal and in ``__main__.log``, and less third-party noise.

- :class:`TerminalProgressBar`: Lightning's rich bar when standard output is a terminal, nothing otherwise
  (a redirected rich bar reaches the log file only once, at the end).
- :class:`ProgressLog`: plain log lines every ``every_n_steps`` training steps (step / total, loss, it/s over the
  steps since the previous line with validation left out, and the ETA at that rate, so a change of load shows at the
  next line instead of being averaged into the whole run; the total of an epoch-bounded run is its epochs' steps), and
  every ``every_n_batches`` validation and test batches (images done / total, img/s from the first batch on, ETA), at
  the end of validation and of testing. Lightning's "Test metric" table is not printed; a run's log ends with
  :func:`metric_summary` instead. What a run will cost before it starts: :mod:`pico_lab.phase_estimate`.
- :func:`quiet_third_party`: drops messages that say nothing about the run (Lightning's logger tip, its
  eval-mode module count, deprecation notices of dependencies, PyOpenGL's INFO lines); warnings about the run
  itself stay. Lightning's messages print once, through the run's own handlers (terminal and ``__main__.log``).
- :func:`log_above_progress_bars`: the run's terminal handlers write to standard output as it is at each line, so
  a line printed while the rich bar draws (the bar replaces ``sys.stdout`` then) lands above the bar, not on it.
"""

from __future__ import annotations

import logging
import math
import sys
import time
import warnings

import lightning as L
from lightning.pytorch.callbacks import RichProgressBar

log = logging.getLogger("pico_lab.progress")

#: (message regex, category) of warnings that carry no information about a run.
NOISE_WARNINGS = (
    (r".*module\(s\) in eval mode at the start of training.*", UserWarning),
    (r".*'set_vital' is deprecated.*", UserWarning),
    (r".*isinstance\(treespec, LeafSpec\)` is deprecated.*", Warning),
    (r".*is smaller than the logging interval Trainer\(log_every_n_steps.*", UserWarning),
    (r".*Importing from timm\.models\.layers is deprecated.*", FutureWarning),
)


#: Loggers of dependencies whose INFO lines say nothing about a run (PyOpenGL, through MuJoCo's EGL renderer:
#: "No OpenGL_accelerate module loaded"; its child loggers inherit the level); their warnings still show.
QUIET_LOGGERS = ("OpenGL",)


class _DropTips(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return "💡 Tip:" not in record.getMessage()


#: Lightning's loggers: ``lightning`` adds its own stderr handler at import ("INFO: ..." lines), and its two
#: subpackages add one with ``propagate=False`` when imported before logging is configured.
LIGHTNING_LOGGERS = ("lightning", "lightning.pytorch", "lightning.fabric")


def quiet_third_party() -> None:
    for message, category in NOISE_WARNINGS:
        warnings.filterwarnings("ignore", message=message, category=category)
    for name in QUIET_LOGGERS:
        logging.getLogger(name).setLevel(logging.WARNING)
    for name in ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero"):
        logger = logging.getLogger(name)
        if not any(isinstance(f, _DropTips) for f in logger.filters):
            logger.addFilter(_DropTips())
    _lightning_through_root()


def _lightning_through_root() -> None:
    """Lightning's messages reach the root's handlers only: each line once, and in the log file too. Left as they
    are when nothing is configured at the root (Lightning's handlers are then the only way they print)."""
    if not logging.getLogger().handlers:
        return
    for name in LIGHTNING_LOGGERS:
        logger = logging.getLogger(name)
        for handler in list(logger.handlers):
            if type(handler) is logging.StreamHandler:  # Lightning's console handlers, not a file or a test's
                logger.removeHandler(handler)
        logger.propagate = True


class _CurrentStream:
    """``sys.stdout`` or ``sys.stderr`` as it is when a line is written, not as it was when the handler was made."""

    def __init__(self, name: str) -> None:
        self.name = name

    def write(self, text: str) -> int:
        return getattr(sys, self.name).write(text)

    def flush(self) -> None:
        getattr(sys, self.name).flush()

    def isatty(self) -> bool:
        return getattr(sys, self.name).isatty()


def log_above_progress_bars() -> None:
    """Point the root's terminal handlers (Hydra's console handler: ``stream: ext://sys.stdout``) at the current
    standard stream. Rich's live display, which Lightning's progress bar uses, swaps ``sys.stdout`` for a proxy
    that prints above the bar; a handler holding the original stream would write onto the bar's line instead."""
    standard = {id(sys.stdout): "stdout", id(sys.__stdout__): "stdout",
                id(sys.stderr): "stderr", id(sys.__stderr__): "stderr"}
    for handler in logging.getLogger().handlers:
        name = standard.get(id(getattr(handler, "stream", None)))
        if type(handler) is logging.StreamHandler and name:
            handler.setStream(_CurrentStream(name))


class TerminalProgressBar(RichProgressBar):
    """The rich progress bar, disabled when standard output is not a terminal (logs get :class:`ProgressLog`)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        if not sys.stdout.isatty():
            self.disable()


def duration(seconds: float) -> str:
    """``45 s``, ``8 min 30 s``, ``1 h 05 min``: a time a person reads at a glance."""
    seconds = int(round(max(0.0, seconds)))
    if seconds < 60:
        return f"{seconds} s"
    if seconds < 3600:
        return f"{seconds // 60} min {seconds % 60} s"
    return f"{seconds // 3600} h {seconds % 3600 // 60:02d} min"


def training_steps(trainer: L.Trainer) -> int | None:
    """The optimiser steps the fit will take: ``max_steps``, or those of ``max_epochs`` epochs (the smaller);
    None for an unbounded fit (``max_epochs=-1``, ``max_steps=-1``)."""
    try:
        total = trainer.max_steps if trainer.max_steps > 0 else trainer.estimated_stepping_batches
    except Exception:  # noqa: BLE001 - Lightning cannot tell (e.g. accumulation that changes per epoch)
        return None
    return int(total) if math.isfinite(total) and total > 0 else None


def evaluation_images(trainer: L.Trainer, stage: str) -> int | None:
    """Images the ``validation`` or ``test`` pass reads (its loaders' data sets, cut at ``limit_*_batches``);
    None when a loader's data set has no length."""
    loaders = trainer.test_dataloaders if stage == "test" else trainer.val_dataloaders
    batches = trainer.num_test_batches if stage == "test" else trainer.num_val_batches
    if loaders is None:
        return None
    total = 0
    for loader, count in zip(loaders if isinstance(loaders, list | tuple) else [loaders], batches):
        try:
            size = len(loader.dataset)
        except (AttributeError, TypeError):
            return None
        batch_size = getattr(loader, "batch_size", None)
        total += min(size, int(count) * batch_size) if batch_size and math.isfinite(count) else size
    return total


#: Metrics of a run's summary line, in this order (the paper's, §4.1); a data set without objects (and so without
#: O-AUROC) shows the image- and pixel-level ones.
SUMMARY_METRICS = ("O-AUROC", "I-AUROC", "AUPRO", "image-AUROC", "pixel-AUROC")


def metric_summary(metrics: dict) -> str:
    """``test, mean of 2 classes (%): O-AUROC 71.1  I-AUROC 70.5  AUPRO 67.9`` of a ``metrics.json``."""
    mean = metrics.get("mean") or {}
    shown = [name for name in SUMMARY_METRICS if mean.get(name) is not None][:3]
    values = "  ".join(f"{name} {100 * float(mean[name]):.1f}" for name in shown) or "no metric defined"
    classes = len(metrics.get("per_class") or {})
    return f"test, mean of {classes} class{'es' if classes != 1 else ''} (%): {values}"


class _EvaluationProgress:
    """Images done of one validation or test pass; the rate counts from its first batch."""

    def __init__(self, stage: str, total: int | None) -> None:
        self.stage, self.total, self.images, self.batches = stage, total, 0, 0
        self.started, self.first_batch, self.loop_end = time.perf_counter(), None, None

    def begin_batch(self) -> None:
        if self.first_batch is None:
            self.first_batch = time.perf_counter()

    def add(self, batch) -> None:
        self.images += len(batch["image"]) if isinstance(batch, dict) and "image" in batch else 0
        self.batches += 1

    def line(self) -> str:
        """``test: 640/4320 images, 7.2 img/s, ETA 8 min 30 s``."""
        elapsed = time.perf_counter() - (self.first_batch or self.started)
        rate = self.images / elapsed if elapsed > 0 else float("nan")
        done = f"{self.images}/{self.total}" if self.total else f"{self.images}"
        eta = f", ETA {duration((self.total - self.images) / rate)}" if self.total and rate > 0 else ""
        return f"{self.stage}: {done} images, {rate:.1f} img/s{eta}"


class ProgressLog(L.Callback):
    """Plain-text progress lines for training, validation and testing."""

    def __init__(self, every_n_steps: int = 25, every_n_batches: int = 20) -> None:
        self.every_n_steps, self.every_n_batches = max(1, int(every_n_steps)), max(1, int(every_n_batches))
        self._window: tuple[float, int] | None = None  # (time, step) the rate of the next line counts from
        self._total: int | None = None
        self._evaluation: _EvaluationProgress | None = None

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._window = None  # set at the first step: what runs before it (the phase estimate) is no part of the rate

    def on_train_batch_start(self, trainer: L.Trainer, pl_module, batch, batch_idx: int) -> None:
        if self._window is None:
            self._window, self._total = (time.perf_counter(), trainer.global_step), training_steps(trainer)
            log.info("training: step %d of %s", trainer.global_step, self._total or "?")

    def on_train_batch_end(self, trainer: L.Trainer, pl_module, outputs, batch, batch_idx: int) -> None:
        step, total = trainer.global_step, self._total
        if self._window is None or (step % self.every_n_steps and step != total):
            return
        now = time.perf_counter()
        elapsed, done = now - self._window[0], step - self._window[1]
        rate = done / elapsed if elapsed > 0 and done > 0 else float("nan")
        self._window = (now, step)
        loss = trainer.callback_metrics.get("train/loss")
        eta = f", ETA {duration((total - step) / rate)}" if total and rate > 0 else ""
        log.info("train step %d/%s, loss %s, %.2f it/s%s", step, total or "?",
                 f"{float(loss):.4f}" if loss is not None else "n/a", rate, eta)

    def on_validation_start(self, trainer: L.Trainer, pl_module) -> None:
        images = None if trainer.sanity_checking else evaluation_images(trainer, "validation")
        self._evaluation = None if trainer.sanity_checking else _EvaluationProgress("validation", images)

    def on_validation_batch_start(self, trainer: L.Trainer, pl_module, batch, batch_idx: int,
                                  dataloader_idx: int = 0) -> None:
        if self._evaluation is not None:
            self._evaluation.begin_batch()

    on_test_batch_start = on_validation_batch_start

    def on_validation_batch_end(self, trainer: L.Trainer, pl_module, outputs, batch, batch_idx: int,
                                dataloader_idx: int = 0) -> None:
        self._evaluation_batch(trainer, batch, batch_idx)

    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module) -> None:
        if trainer.sanity_checking:
            return
        if self._window is not None:  # the training rate leaves validation out
            self._window = (time.perf_counter(), trainer.global_step)
        loss = trainer.callback_metrics.get("val/loss")
        log.info("validation done (step %d)%s", trainer.global_step,
                 f", val/loss {float(loss):.4f}" if loss is not None else "")

    def on_test_start(self, trainer: L.Trainer, pl_module) -> None:
        trainer.test_loop.verbose = False  # Lightning's raw "Test metric" table: metric_summary ends the log instead
        self._evaluation = _EvaluationProgress("test", evaluation_images(trainer, "test"))
        batches = trainer.num_test_batches
        log.info("testing: %s image(s) in %s batch(es)", self._evaluation.total or "?",
                 sum(batches) if batches else "?")

    def on_test_batch_end(self, trainer: L.Trainer, pl_module, outputs, batch, batch_idx: int,
                          dataloader_idx: int = 0) -> None:
        self._evaluation_batch(trainer, batch, batch_idx)
        batches = trainer.num_test_batches
        if self._evaluation is not None and batches and sum(batches) == self._evaluation.batches:
            # the loop's end, logged at its last batch: the evaluator computes the metrics in on_test_epoch_end,
            # before any callback's on_test_end, so a line there would count them as the loop's time
            self._evaluation.loop_end = time.perf_counter()
            log.info("test: %d image(s) in %s; computing metrics and figures", self._evaluation.images,
                     duration(self._evaluation.loop_end - self._evaluation.started))

    def _evaluation_batch(self, trainer: L.Trainer, batch, batch_idx: int) -> None:
        if self._evaluation is None or trainer.sanity_checking:
            return
        self._evaluation.add(batch)
        if (batch_idx + 1) % self.every_n_batches == 0:
            log.info("%s", self._evaluation.line())

    def on_test_end(self, trainer: L.Trainer, pl_module) -> None:
        progress = self._evaluation or _EvaluationProgress("test", None)
        if progress.loop_end is None:  # a loop that ended early (limit_test_batches=0.0, no batches counted)
            log.info("test: %d image(s) in %s; computing metrics and figures", progress.images,
                     duration(time.perf_counter() - progress.started))
        else:  # the figures (RunFigures, later callbacks' on_test_end) follow
            log.info("test: metrics in %s", duration(time.perf_counter() - progress.loop_end))
