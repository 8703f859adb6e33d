"""Checkpoint files that cannot be used: one line that says what is wrong, never "use weights_only=False"."""

from __future__ import annotations

import pickle

import pytest
import torch

from pico_lab.models.loading import CheckpointError, read_checkpoint


class _Code:  # an object a weights-only load refuses to unpickle
    pass


@pytest.mark.parametrize(
    "name, write, expected",
    [
        ("empty.ckpt", lambda p: p.write_bytes(b""), "is empty (0 bytes)"),
        ("garbage.ckpt", lambda p: p.write_bytes(b"not a checkpoint at all"), "is not a torch checkpoint"),
        ("pickled.ckpt", lambda p: p.write_bytes(pickle.dumps({"a": 1})), "is not a torch checkpoint"),
        ("code.ckpt", lambda p: torch.save({"state_dict": {}, "x": _Code()}, p), "holds objects other than"),
        ("foreign.ckpt", lambda p: torch.save({"weights": torch.zeros(2)}, p), "not written by PiCo-Lab"),
    ],
)
def test_unusable_checkpoint_is_one_clear_line(tmp_path, name, write, expected):
    path = tmp_path / name
    write(path)
    with pytest.raises(CheckpointError) as info:
        read_checkpoint(path)
    message = str(info.value)
    assert expected in message and str(path) in message
    assert "weights_only=False" not in message and "\n" not in message


def test_truncated_checkpoint_says_so(tmp_path):
    path = tmp_path / "whole.ckpt"
    torch.save({"state_dict": {"w": torch.zeros(1000)}, "hyper_parameters": {"config": {}}}, path)
    data = path.read_bytes()
    cut = tmp_path / "cut.ckpt"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated"):
        read_checkpoint(cut)


def test_missing_checkpoint(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        read_checkpoint(tmp_path / "nope.ckpt")


@pytest.mark.slow
def test_task_test_with_a_damaged_checkpoint_is_one_error_line_and_leaves_no_run(cli, tmp_path):
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"\x00" * 64)
    result = cli("task=test", "+experiment=smoke", f"ckpt={junk}", f"paths.root_dir={tmp_path}")
    assert result.returncode != 0
    assert result.stderr.strip().splitlines()[-1].startswith("error: checkpoint") and "Traceback" not in result.stderr
    runs = tmp_path / "outputs" / "runs" / "smoke"
    assert not runs.exists() or not any(runs.iterdir()), "a run that never started leaves no folder"
