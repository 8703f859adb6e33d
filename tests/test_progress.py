"""Progress lines in the log file, and third-party noise kept out of it."""

from __future__ import annotations

import pytest

from pico_lab import progress


@pytest.mark.slow
def test_log_file_follows_training_and_testing_without_noise(cli, tmp_path):
    result = cli("+experiment=smoke", "callbacks.progress_log.every_n_steps=2", f"paths.root_dir={tmp_path}")
    assert result.returncode == 0, result.stderr[-3000:]
    (log_file,) = (tmp_path / "outputs" / "runs").rglob("__main__.log")
    text = log_file.read_text()
    assert "train step 2/" in text and "it/s" in text and "loss" in text
    assert "validation done" in text and "testing: " in text and "computing metrics and figures" in text
    assert "test: metrics in " in text  # the loop's line at its last batch, then the metrics' own
    everything = text + result.stdout + result.stderr
    assert "💡 Tip" not in everything and "module(s) in eval mode" not in everything
    assert "weights_only` was not set" not in everything
    assert "OpenGL_accelerate" not in everything  # PyOpenGL's INFO line at start-up (MuJoCo's EGL renderer)
    terminal = result.stdout + result.stderr
    assert terminal.count("GPU available:") == 1 and "INFO: " not in terminal  # Lightning's lines once, ours
    assert text.count("GPU available:") == 1  # and in the log file


@pytest.fixture
def root_console(monkeypatch):
    """A console handler on the root logger made the way Hydra makes its own (``stream: ext://sys.stdout``), and
    Lightning's loggers as they were: both put back after the test."""
    import logging
    import sys

    import lightning  # noqa: F401 - its import adds its console handler

    saved = {name: (logging.getLogger(name).handlers[:], logging.getLogger(name).propagate)
             for name in progress.LIGHTNING_LOGGERS}
    handler = logging.StreamHandler(sys.stdout)
    root = logging.getLogger()
    root.addHandler(handler)
    yield handler
    root.removeHandler(handler)
    for name, (handlers, propagate) in saved.items():
        logging.getLogger(name).handlers[:] = handlers
        logging.getLogger(name).propagate = propagate


def _handlers_below_root(name: str) -> list:
    import logging

    logger, found = logging.getLogger(name), []
    while logger is not None and logger is not logging.getLogger():
        found += logger.handlers
        if not logger.propagate:
            return found + ["(stops before the root)"]
        logger = logger.parent
    return found


def test_lightning_messages_reach_only_the_run_handlers(root_console):
    """Lightning's own console handler printed each of its lines a second time ("INFO: Restoring states ..."
    beside the run log's line of the same message)."""
    progress.quiet_third_party()
    for name in ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero"):
        assert _handlers_below_root(name) == [], name


def test_log_lines_print_above_a_live_progress_bar(root_console):
    """Rich's live display (Lightning's progress bar) swaps ``sys.stdout`` for a proxy that prints above the bar;
    a handler that kept the stream of its start wrote onto the bar's line instead."""
    import io
    import logging

    from rich.console import Console
    from rich.live import Live

    progress.log_above_progress_bars()
    terminal = io.StringIO()
    console = Console(file=terminal, force_terminal=True, width=60)
    with Live("BAR", console=console, redirect_stdout=True, auto_refresh=False):
        logging.getLogger("pico_lab.test").warning("a log line")
    shown = terminal.getvalue()
    assert "a log line" in shown and shown.index("a log line") < shown.rindex("BAR")


def test_the_training_rate_and_eta_follow_the_latest_steps_and_leave_validation_out(monkeypatch, caplog):
    """After a slow stretch (a machine shared with another job) the rate averaged over the whole run kept the ETA
    far off; each line now counts the steps since the previous one, and a validation pass in between is no part
    of it."""
    import logging
    from types import SimpleNamespace

    clock = {"now": 0.0}
    monkeypatch.setattr(progress.time, "perf_counter", lambda: clock["now"])
    trainer = SimpleNamespace(global_step=0, max_steps=200, sanity_checking=False, callback_metrics={})
    callback = progress.ProgressLog(every_n_steps=25)
    callback.on_train_start(trainer, None)

    def steps(count: int, seconds_each: float) -> None:
        for _ in range(count):
            callback.on_train_batch_start(trainer, None, None, 0)
            clock["now"] += seconds_each
            trainer.global_step += 1
            callback.on_train_batch_end(trainer, None, None, None, 0)

    with caplog.at_level(logging.INFO, logger=progress.log.name):
        steps(50, 10.0)  # slow: 0.10 it/s
        clock["now"] += 600.0  # a validation pass of 10 min
        callback.on_validation_epoch_end(trainer, None)
        steps(25, 1.0)  # fast again: 1.00 it/s
    last = caplog.records[-1].getMessage()
    assert last.startswith("train step 75/200, ") and ", 1.00 it/s, ETA 2 min 5 s" in last, last


def test_the_test_loop_ends_at_its_last_batch_and_the_metrics_are_timed_apart(monkeypatch, caplog):
    """The evaluator computes the metrics in ``on_test_epoch_end``, before any callback's ``on_test_end``: the
    loop's line comes at its last batch, and the metrics' seconds have a line of their own."""
    import logging
    from types import SimpleNamespace

    clock = {"now": 0.0}
    monkeypatch.setattr(progress.time, "perf_counter", lambda: clock["now"])
    monkeypatch.setattr(progress, "evaluation_images", lambda trainer, stage: 6)
    trainer = SimpleNamespace(num_test_batches=[3], sanity_checking=False, test_loop=SimpleNamespace(verbose=True))
    callback = progress.ProgressLog(every_n_batches=100)
    batch = {"image": [0, 0]}
    with caplog.at_level(logging.INFO, logger=progress.log.name):
        callback.on_test_start(trainer, None)
        for index in range(3):
            callback.on_test_batch_start(trainer, None, batch, index)
            clock["now"] += 10.0
            callback.on_test_batch_end(trainer, None, {}, batch, index)
        clock["now"] += 125.0  # the evaluator's on_test_epoch_end
        callback.on_test_end(trainer, None)
    lines = [record.getMessage() for record in caplog.records]
    assert lines[-2] == "test: 6 image(s) in 30 s; computing metrics and figures", lines
    assert lines[-1] == "test: metrics in 2 min 5 s", lines
