"""A run killed with SIGKILL mid-epoch resumes from its last checkpoint to the same result; reruns repeat."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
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


def computed(run: Path) -> dict:
    """A run's ``metrics.json`` without ``provenance``: that block records how the run was made (its command, times,
    memory), which differs between two runs that compute the same numbers."""
    metrics = json.loads((run / "metrics.json").read_text())
    metrics.pop("provenance", None)
    return metrics


def _weights(run: Path) -> dict:
    return torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]


@pytest.mark.slow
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
    assert computed(finished) == computed(reference)
    ref_w, res_w = _weights(reference), _weights(finished)
    for name, value in ref_w.items():
        assert torch.allclose(value.float(), res_w[name].float(), atol=1e-6, rtol=0), name


@pytest.mark.slow
def test_same_seed_gives_identical_metrics(cli, tmp_path):
    for name in ("a", "b"):
        assert cli("+experiment=smoke", "seed=5", f"paths.root_dir={tmp_path / name}").returncode == 0
    (a,), (b,) = _finished(tmp_path / "a"), _finished(tmp_path / "b")
    assert computed(a) == computed(b)
    for name, value in _weights(a).items():
        assert torch.equal(value, _weights(b)[name]), name


@pytest.mark.slow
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
    assert computed(crashed / job) == computed(reference / job)
    # one training curve from step 0: the rows logged before each kill are kept (CSVLogger deletes the file)
    assert _logged(crashed / job) == _logged(reference / job)


def _logged(job: Path) -> list[tuple[str, str]]:
    """(step, train loss) of every training row of a job's CSV log."""
    with (job / "logs" / "metrics.csv").open(newline="") as file:
        rows = list(csv.DictReader(file))
    return [(row["step"], row["train/loss"]) for row in rows if row.get("train/loss")]


# PiCo-Sim runs are paired (data.pairs=mixed): one class, 3 train objects x 3 views x 2 lights = 18 images, 4 anchors
# + 4 partners per step, so 4 steps an epoch; the toy model at 64 px keeps each run to its start-up time.
PAIRED = [
    "+experiment=smoke", "data=pico_sim", "data.sim.categories=[Cube]", "data.sim.good_objects=7",
    "data.sim.ng_objects=3", "data.sim.views=[0,120,240]", "data.sim.illuminations=[I04,I07]",
    "data.sim.shadow_size=256", "+data.sim.cell.offsamples=0", "data.render_processes=1", "data.image_size=64",
    "data.mask_size=64", "data.batch_size=8", "trainer.max_epochs=3", "seed=3",
    "callbacks.model_checkpoint.every_n_train_steps=2", "callbacks.evaluator.bootstrap_samples=0",
    "callbacks.evaluator.figures=false",
]


@pytest.mark.slow
def test_paired_run_killed_mid_epoch_twice_resumes_to_the_uninterrupted_run(cli, tmp_path):
    """Killed in epoch 0 and again in epoch 1 (after resuming), a paired run ends as the uninterrupted one: every
    resumed epoch draws the anchors and partners of its own epoch, also after the epoch it was resumed in."""
    reference, crashed = tmp_path / "reference", tmp_path / "crash"
    common = [*PAIRED, f"paths.root_dir={tmp_path}"]  # one data_dir: the reference run renders the set once
    done = cli("-m", *common, f"hydra.sweep.dir={reference}", timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    (job,) = [p.name for p in reference.iterdir() if (p / "metrics.json").is_file()]
    (tmp_path / "fault.py").write_text(KILLER)
    partial = crashed / job / "checkpoints" / "last.ckpt"
    for extra, step in (([], 3), (["resume=true"], 7)):  # checkpoints at step 2 (epoch 0) and 6 (epoch 1)
        killed = cli("-m", *common, f"hydra.sweep.dir={crashed}", f"hydra.sweep.subdir='{job}'", *extra,
                     "+callbacks.killer._target_=fault.KillAtStep", f"+callbacks.killer.step={step}",
                     env={"PYTHONPATH": str(tmp_path)})
        assert killed.returncode == -9, f"expected SIGKILL, got {killed.returncode}: {killed.stderr[-2000:]}"
        assert torch.load(partial, weights_only=True)["global_step"] == step - 1
    resumed = cli("-m", *common, f"hydra.sweep.dir={crashed}", "resume=true")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert f"continuing from {partial}" in resumed.stdout + resumed.stderr

    assert len(_logged(reference / job)) == 12
    assert _logged(crashed / job) == _logged(reference / job)
    assert computed(crashed / job) == computed(reference / job)
    ref_w, res_w = _weights(reference / job), _weights(crashed / job)
    for name, value in ref_w.items():
        assert torch.allclose(value.float(), res_w[name].float(), atol=1e-6, rtol=0), name


def _epoch_batches(loader, epoch: int) -> list[list[tuple[int, int]]]:
    """(anchor, partner) of each batch of ``epoch``, set as Lightning's fit loop sets it."""
    from lightning.fabric.utilities.data import _set_sampler_epoch

    _set_sampler_epoch(loader, epoch)
    return [[(anchor, partner) for anchor, partner, _ in batch] for batch in loader.batch_sampler]


def test_paired_loader_follows_the_epoch_lightning_sets(tmp_path):
    """Lightning calls set_epoch on ``loader.sampler`` and ``loader.batch_sampler.sampler``: the pair sampler must be
    reached there, and both its anchor order and its partner draws must change with the epoch."""
    from test_data_m2ad import make_m2ad
    from torch.utils.data import DataLoader

    from pico_lab.data.m2ad import M2ADDataModule
    from pico_lab.data.pairs import PairBatchSampler, PairedDataset
    from pico_lab.data.records import ImageDataset
    from pico_lab.data.sampling import ShardSampler

    dm = M2ADDataModule(str(make_m2ad(tmp_path / "M2AD", classes=("Cube",))), image_size=16, mask_size=16,
                        batch_size=8, num_workers=0, pairs="mixed")
    dm.setup("fit")
    loader = dm.train_dataloader()
    first, second = _epoch_batches(loader, 0), _epoch_batches(loader, 1)
    assert [a for b in first for a, _ in b] != [a for b in second for a, _ in b], "anchor order of epoch 1 = epoch 0"
    assert _epoch_batches(loader, 0) == first  # and epoch 0 again is epoch 0 (resume replays it)

    class FixedOrder(ShardSampler):
        """Anchors in file order every epoch, with an epoch: only the partner draws can change."""

        epoch = 0

        def set_epoch(self, epoch: int) -> None:
            self.epoch = epoch

    paired = PairedDataset(ImageDataset(dm.train_records, 16, 16), "mixed")
    fixed = DataLoader(paired, batch_sampler=PairBatchSampler(paired, FixedOrder(len(paired)), 4, 0, True))
    assert _epoch_batches(fixed, 0) != _epoch_batches(fixed, 1), "partners of epoch 1 = epoch 0"
