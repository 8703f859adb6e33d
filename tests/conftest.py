"""Shared fixtures: run the CLI as a user would, compose configs like Hydra does."""

from __future__ import annotations

import atexit
import os
from pathlib import Path

import pytest
from warm_cli import WarmCli

REPO = Path(__file__).resolve().parent.parent

os.environ.setdefault("WANDB_MODE", "disabled")
os.environ.setdefault("MUJOCO_GL", "egl")

# Under pytest-xdist (`-n auto` in pyproject.toml) the cores are shared out between the workers, so that two
# workers on two cores do not each start two compute threads; the CLI subprocesses inherit the share.
_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _WORKERS > 1:
    _THREADS = str(max(1, len(os.sched_getaffinity(0)) // _WORKERS))
    os.environ.setdefault("OMP_NUM_THREADS", _THREADS)
    import torch

    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))


_WARM_CLI = WarmCli()
atexit.register(_WARM_CLI.close)


def run_cli(*args: str, cwd: Path | None = None, env: dict | None = None, timeout: int = 300):
    """``python -m pico_lab ARGS`` as a process of its own, forked from one that has already imported torch and
    Lightning (``tests/warm_cli.py``); returns the CompletedProcess (text), as ``subprocess.run`` would."""
    full_env = {**os.environ, "WANDB_MODE": "disabled", "HYDRA_FULL_ERROR": "0", **(env or {})}
    return _WARM_CLI.run(list(args), cwd=cwd or REPO, env=full_env, timeout=timeout)


@pytest.fixture
def cli():
    return run_cli


@pytest.fixture(scope="session")
def smoke_checkpoint(tmp_path_factory) -> Path:
    """The ``last.ckpt`` of one ``+experiment=smoke`` run, trained once per test session: the xdist workers share it
    through their common temporary folder (the first to ask trains it under a file lock, the others wait and read).
    Tests read it; one that changes a checkpoint changes a copy."""
    import fcntl

    base = tmp_path_factory.getbasetemp()
    shared = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    root = shared / "smoke_checkpoint"
    with open(shared / "smoke_checkpoint.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        found = sorted(root.rglob("last.ckpt"))
        if not found:
            result = run_cli("+experiment=smoke", f"paths.root_dir={root}")
            assert result.returncode == 0, result.stderr[-2000:]
            found = sorted(root.rglob("last.ckpt"))
    (ckpt,) = found
    return ckpt
