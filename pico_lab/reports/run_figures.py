"""``RunFigures``: the callback that draws a test run's figures once its evaluator has written the predictions.

The evaluator (:class:`~pico_lab.evaluation.evaluator.Evaluator`) only scores; drawing is reporting. Every task
that builds its trainer with :func:`pico_lab.tasks.common.build_trainer` gets one :class:`RunFigures` after each
evaluator whose ``figures`` is true (``callbacks.evaluator.figures``): the files of
:func:`~pico_lab.reports.figures.run_figures` in the evaluator's ``output_dir`` (the ones ``task=report`` redraws
from the same predictions), also sent to the loggers that take images.
"""

from __future__ import annotations

from collections.abc import Sequence

import lightning as L

from pico_lab.evaluation.evaluator import Evaluator
from pico_lab.evaluation.predictions import load_predictions
from pico_lab.reports.figures import log_figures, write_run_figures


class RunFigures(L.Callback):
    """Draw ``evaluator``'s run figures from its ``predictions/`` at the end of every test pass (rank 0 only)."""

    def __init__(self, evaluator: Evaluator) -> None:
        self.evaluator = evaluator

    def on_test_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        # on_test_end comes after every callback's on_test_epoch_end, where the evaluator writes the predictions
        if trainer.is_global_zero:
            predictions = load_predictions(self.evaluator.predictions_dir)
            log_figures(trainer, write_run_figures(predictions, self.evaluator.output_dir))


def with_run_figures(callbacks: Sequence[L.Callback]) -> list[L.Callback]:
    """``callbacks`` with a :class:`RunFigures` right after each :class:`Evaluator` whose ``figures`` is true."""
    result: list[L.Callback] = []
    for callback in callbacks:
        result.append(callback)
        if isinstance(callback, Evaluator) and callback.figures:
            result.append(RunFigures(callback))
    return result
