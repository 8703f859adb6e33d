"""Progress lines in the log file, and third-party noise kept out of it."""

from __future__ import annotations

import pytest


@pytest.mark.slow
def test_log_file_follows_training_and_testing_without_noise(cli, tmp_path):
    result = cli("+experiment=smoke", "callbacks.progress_log.every_n_steps=2", f"paths.root_dir={tmp_path}")
    assert result.returncode == 0, result.stderr[-3000:]
    (log_file,) = (tmp_path / "outputs" / "runs").rglob("__main__.log")
    text = log_file.read_text()
    assert "train step 2/" in text and "it/s" in text and "loss" in text
    assert "validation done" in text and "testing: " in text and "computing metrics and figures" in text
    everything = text + result.stdout + result.stderr
    assert "💡 Tip" not in everything and "module(s) in eval mode" not in everything
    assert "weights_only` was not set" not in everything
    assert "OpenGL_accelerate" not in everything  # PyOpenGL's INFO line at start-up (MuJoCo's EGL renderer)
