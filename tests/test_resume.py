"""A run killed with SIGKILL mid-epoch resumes from its last checkpoint to the same result; reruns repeat."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import torch

KILLER = '''
import os, signal
import lightning as L


class KillAtStep(L.Callback):
    """Fault injection for the test: SIGKILL this process after training step ``step``."""

    def __init__(self, step: int) -> None:
        self.step = step

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if trainer.global_step == self.step:
            os.kill(os.getpid(), signal.SIGKILL)
'''

RUN = ["+experiment=smoke", "trainer.max_epochs=3", "callbacks.model_checkpoint.every_n_train_steps=5", "seed=3"]


def _finished(root: Path) -> list[Path]:
    return sorted(p.parent for p in (root / "outputs" / "runs").rglob("metrics.json"))


def _weights(run: Path) -> dict:
    return torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]


def test_sigkill_mid_epoch_then_resume_equals_uninterrupted(cli, tmp_path):
    reference_root, crash_root = tmp_path / "reference", tmp_path / "crash"
    assert cli(*RUN, f"paths.root_dir={reference_root}").returncode == 0
    (reference,) = _finished(reference_root)

    (tmp_path / "fault.py").write_text(KILLER)
    env = {"PYTHONPATH": str(tmp_path)}
    killed = cli(
        *RUN,
        "+callbacks.killer._target_=fault.KillAtStep",
        "+callbacks.killer.step=12",
        f"paths.root_dir={crash_root}",
        env=env,
    )
    assert killed.returncode == -9, f"expected SIGKILL, got {killed.returncode}: {killed.stderr[-2000:]}"
    (partial,) = (crash_root / "outputs" / "runs").rglob("last.ckpt")
    assert torch.load(partial, weights_only=True)["global_step"] == 10  # step-interval checkpoint, mid-epoch 2
    assert not list(partial.parent.parent.glob("*.tmp")) and not list(partial.parent.glob(".*.tmp"))

    resumed = cli(*RUN, "resume=true", f"paths.root_dir={crash_root}")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "resume=true: continuing from" in resumed.stdout + resumed.stderr
    # the resumed fit reads its checkpoint weights-only, as every other loader (no unsafe-load warning)
    assert "weights_only` was not set" not in resumed.stdout + resumed.stderr
    (finished,) = _finished(crash_root)
    assert json.loads((finished / "metrics.json").read_text()) == json.loads((reference / "metrics.json").read_text())
    ref_w, res_w = _weights(reference), _weights(finished)
    for name, value in ref_w.items():
        assert torch.allclose(value.float(), res_w[name].float(), atol=1e-6, rtol=0), name


def test_same_seed_gives_identical_metrics(cli, tmp_path):
    for name in ("a", "b"):
        assert cli("+experiment=smoke", "seed=5", f"paths.root_dir={tmp_path / name}").returncode == 0
    (a,), (b,) = _finished(tmp_path / "a"), _finished(tmp_path / "b")
    assert (a / "metrics.json").read_bytes() == (b / "metrics.json").read_bytes()
    for name, value in _weights(a).items():
        assert torch.equal(value, _weights(b)[name]), name


def test_killed_sweep_job_resumes_in_its_own_folder(cli, tmp_path):
    """A sweep into a fixed ``hydra.sweep.dir`` killed mid-job, twice: ``resume=true`` finds that job's folder (its
    name ignores ``resume``), continues from its own ``last.ckpt`` and ends as the uninterrupted sweep job does."""
    reference, crashed = tmp_path / "reference", tmp_path / "crash"
    assert cli("-m", *RUN, f"hydra.sweep.dir={reference}").returncode == 0
    (job,) = [p.name for p in reference.iterdir() if (p / "metrics.json").is_file()]
    (tmp_path / "fault.py").write_text(KILLER)
    killed = cli("-m", *RUN, f"hydra.sweep.dir={crashed}", f"hydra.sweep.subdir='{job}'",  # the fault's overrides
                 "+callbacks.killer._target_=fault.KillAtStep", "+callbacks.killer.step=12",  # would rename it
                 env={"PYTHONPATH": str(tmp_path)})
    assert killed.returncode == -9, f"expected SIGKILL, got {killed.returncode}: {killed.stderr[-2000:]}"
    partial = crashed / job / "checkpoints" / "last.ckpt"
    assert torch.load(partial, weights_only=True)["global_step"] == 10
    # stopped a second time, after resuming: a job of the long sweeps is stopped for every session's end
    killed = cli("-m", *RUN, f"hydra.sweep.dir={crashed}", f"hydra.sweep.subdir='{job}'", "resume=true",
                 "+callbacks.killer._target_=fault.KillAtStep", "+callbacks.killer.step=17",
                 env={"PYTHONPATH": str(tmp_path)})
    assert killed.returncode == -9, f"expected SIGKILL, got {killed.returncode}: {killed.stderr[-2000:]}"
    assert torch.load(partial, weights_only=True)["global_step"] == 15

    resumed = cli("-m", *RUN, f"hydra.sweep.dir={crashed}", "resume=true")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert f"continuing from {partial}" in resumed.stdout + resumed.stderr
    assert json.loads((crashed / job / "metrics.json").read_text()) == json.loads(
        (reference / job / "metrics.json").read_text())
    # one training curve from step 0: the rows logged before each kill are kept (CSVLogger deletes the file)
    assert _logged(crashed / job) == _logged(reference / job)


def _logged(job: Path) -> list[tuple[str, str]]:
    """(step, train loss) of every training row of a job's CSV log."""
    with (job / "logs" / "metrics.csv").open(newline="") as file:
        rows = list(csv.DictReader(file))
    return [(row["step"], row["train/loss"]) for row in rows if row.get("train/loss")]
