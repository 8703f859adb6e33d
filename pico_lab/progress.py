"""Progress a person can follow in a terminal and in ``__main__.log``, and less third-party noise.

- :class:`TerminalProgressBar`: Lightning's rich bar when standard output is a terminal, nothing otherwise
  (a redirected rich bar reaches the log file only once, at the end).
- :class:`ProgressLog`: plain log lines every ``every_n_steps`` training steps (step / max, loss, it/s from the
  first step on, ETA), at the end of validation, and every ``every_n_batches`` test batches (images done / total).
  What a run will cost before it starts: :mod:`pico_lab.phase_estimate`.
- :func:`quiet_third_party`: drops messages that say nothing about the run (Lightning's logger tip, its
  eval-mode module count, deprecation notices of dependencies, PyOpenGL's INFO lines); warnings about the run
  itself stay.
"""

from __future__ import annotations

import logging
import sys
import time
import warnings
from datetime import timedelta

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


def quiet_third_party() -> None:
    for message, category in NOISE_WARNINGS:
        warnings.filterwarnings("ignore", message=message, category=category)
    for name in QUIET_LOGGERS:
        logging.getLogger(name).setLevel(logging.WARNING)
    for name in ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero"):
        logger = logging.getLogger(name)
        if not any(isinstance(f, _DropTips) for f in logger.filters):
            logger.addFilter(_DropTips())


class TerminalProgressBar(RichProgressBar):
    """The rich progress bar, disabled when standard output is not a terminal (logs get :class:`ProgressLog`)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        if not sys.stdout.isatty():
            self.disable()


def _eta(seconds: float) -> str:
    return str(timedelta(seconds=int(max(0.0, seconds))))


class ProgressLog(L.Callback):
    """Plain-text progress lines for training, validation and testing."""

    def __init__(self, every_n_steps: int = 25, every_n_batches: int = 20) -> None:
        self.every_n_steps, self.every_n_batches = max(1, int(every_n_steps)), max(1, int(every_n_batches))
        self._start: tuple[float, int] | None = None
        self._test_images = 0

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._start = None  # set at the first step: what runs before it (the phase estimate) is no part of the rate

    def on_train_batch_start(self, trainer: L.Trainer, pl_module, batch, batch_idx: int) -> None:
        if self._start is None:
            self._start = (time.perf_counter(), trainer.global_step)
            log.info("training: step %d of %s", trainer.global_step,
                     trainer.max_steps if trainer.max_steps > 0 else "?")

    def on_train_batch_end(self, trainer: L.Trainer, pl_module, outputs, batch, batch_idx: int) -> None:
        step, total = trainer.global_step, trainer.max_steps
        if self._start is None or (step % self.every_n_steps and step != total):
            return
        elapsed, done = time.perf_counter() - self._start[0], step - self._start[1]
        rate = done / elapsed if elapsed > 0 else float("nan")
        loss = trainer.callback_metrics.get("train/loss")
        eta = f", ETA {_eta((total - step) / rate)}" if total > 0 and rate > 0 else ""
        log.info("train step %d/%s, loss %s, %.2f it/s%s", step, total if total > 0 else "?",
                 f"{float(loss):.4f}" if loss is not None else "n/a", rate, eta)

    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module) -> None:
        if trainer.sanity_checking:
            return
        loss = trainer.callback_metrics.get("val/loss")
        log.info("validation done (step %d)%s", trainer.global_step,
                 f", val/loss {float(loss):.4f}" if loss is not None else "")

    def on_test_start(self, trainer: L.Trainer, pl_module) -> None:
        self._test_images, self._test_start = 0, time.perf_counter()
        batches = trainer.num_test_batches
        log.info("testing: %s batch(es)", sum(batches) if batches else "?")

    def on_test_batch_end(self, trainer: L.Trainer, pl_module, outputs, batch, batch_idx: int,
                          dataloader_idx: int = 0) -> None:
        self._test_images += len(batch["image"])
        if (batch_idx + 1) % self.every_n_batches == 0:
            rate = self._test_images / max(time.perf_counter() - self._test_start, 1e-9)
            log.info("test: %d image(s) done, %.1f img/s", self._test_images, rate)

    def on_test_end(self, trainer: L.Trainer, pl_module) -> None:
        log.info("test: %d image(s) in %s; computing metrics and figures", self._test_images,
                 _eta(time.perf_counter() - self._test_start))
