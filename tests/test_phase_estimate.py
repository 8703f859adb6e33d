"""The phase estimate at a run's start: it is logged, can be switched off, and changes nothing the run computes."""

from __future__ import annotations

import csv
import json
import random
from pathlib import Path

import numpy as np
import pytest
import torch
from test_resume import PAIRED
from torch.utils.data import DataLoader

from pico_lab.data.sampling import EpochShuffleSampler
from pico_lab.phase_estimate import evaluated_rows, new_images_per_step, preserved_rng


def _run(cli, root: Path, *overrides: str) -> tuple[Path, str]:
    done = cli(*overrides, f"paths.root_dir={root}", timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    (metrics,) = (root / "outputs" / "runs").rglob("metrics.json")
    return metrics.parent, (metrics.parent / "__main__.log").read_text()


def _losses(run: Path) -> list[tuple[str, str]]:
    with (run / "logs" / "metrics.csv").open(newline="") as file:
        return [(row["step"], row["train/loss"]) for row in csv.DictReader(file) if row.get("train/loss")]


def _results(run: Path) -> dict:
    return {k: v for k, v in json.loads((run / "metrics.json").read_text()).items() if k != "provenance"}


def _same_run(on: Path, off: Path) -> None:
    assert _losses(on) and _losses(on) == _losses(off)  # every step's loss, as logged
    assert _results(on) == _results(off)
    weights_on = torch.load(on / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    weights_off = torch.load(off / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    assert weights_on.keys() == weights_off.keys()
    for name, value in weights_on.items():
        assert torch.equal(value, weights_off[name]), name


@pytest.mark.slow
def test_estimate_is_logged_changes_nothing_and_switches_off(cli, tmp_path):
    run = ["+experiment=smoke", "seed=3", "trainer.max_epochs=3", "estimate=true"]  # true: a run this short too
    on, on_log = _run(cli, tmp_path / "on", *run)
    off, off_log = _run(cli, tmp_path / "off", *run, "estimate=false")
    _same_run(on, off)

    assert "estimate: train " in on_log and "validation " in on_log and "with metrics and figures" in on_log
    assert on_log.index("estimate: train") < on_log.index("training: step 0")  # before the first step
    assert "phases against the estimate: train" in on_log
    assert "estimate:" not in off_log and "against the estimate" not in off_log
    on_block, off_block = (json.loads((r / "metrics.json").read_text())["provenance"] for r in (on, off))
    assert set(on_block["estimate_seconds"]) == {"train", "validation", "test"} and "estimate" in on_block[
        "phase_seconds"]
    assert off_block["estimate_seconds"] is None and "estimate" not in off_block["phase_seconds"]


@pytest.mark.slow
def test_estimate_must_be_auto_or_a_boolean(cli, tmp_path):
    done = cli("+experiment=smoke", "estimate=often", f"paths.root_dir={tmp_path}")
    assert done.returncode == 1
    assert done.stderr.strip().splitlines()[-1] == "error: estimate='often'; expected auto, true or false"


@pytest.mark.slow
def test_estimate_changes_nothing_on_a_paired_pico_sim_run(cli, tmp_path):
    """Paired batches (anchors and partners drawn from generators of the run's samplers), a rendered set, workers."""
    on, on_log = _run(cli, tmp_path / "on", *PAIRED, "estimate=true")
    off, _ = _run(cli, tmp_path / "off", *PAIRED, "estimate=false")
    _same_run(on, off)
    assert "estimate: train" in on_log


def test_the_measurement_puts_every_random_state_back():
    """torch's fork_rng alone would leave numpy's and Python's generators advanced."""
    def seed() -> None:
        torch.manual_seed(0)
        np.random.seed(0)
        random.seed(0)

    seed()
    with preserved_rng(torch.device("cpu")):
        torch.rand(5), np.random.rand(5), random.random()
    after = torch.rand(2), np.random.rand(2), random.random()
    seed()
    assert torch.equal(after[0], torch.rand(2))
    assert (after[1] == np.random.rand(2)).all() and after[2] == random.random()


def test_new_images_follow_the_samplers_epoch_by_epoch():
    """The count of images a step reads for the first time, as a feature cache sees them: everything in the first
    epoch, nothing after it (drop_last: the images an epoch leaves out are new when a later epoch reads them)."""
    loader = DataLoader(list(range(10)), batch_size=4, sampler=EpochShuffleSampler(10, seed=1), drop_last=True)
    seen, expected = set(), []
    for epoch in range(3):
        sampler = EpochShuffleSampler(10, seed=1)
        sampler.set_epoch(epoch)
        order = list(sampler)
        for batch in (order[:4], order[4:8]):
            expected.append(len(set(batch) - seen))
            seen.update(batch)
    assert expected[:2] == [4, 4] and sum(expected[2:]) == 1  # epoch 1 reads one of the two epoch 0 left out
    assert new_images_per_step(loader, 0, 6, per_epoch=2) == expected
    assert new_images_per_step(loader, 2, 2, per_epoch=2) == [4, 4]  # a resumed run's cache starts empty
    assert new_images_per_step(loader, 0, 3, per_epoch=1)[:1] == [4]  # limit_train_batches: 1 batch an epoch


def test_the_test_batch_timed_on_validation_images_counts_a_test_batchs_images(monkeypatch):
    """The test phase is timed on a validation batch (no test image is read before the test pass); a paired validation
    batch holds half the images of a test batch, and the estimate must scale by that, not by batches alone."""
    from contextlib import nullcontext
    from types import SimpleNamespace

    from torch import nn

    from pico_lab import phase_estimate

    clock = [0.0]
    monkeypatch.setattr(phase_estimate.time, "perf_counter", lambda: clock[0])

    class OneSecondAnImage(nn.Module):
        training_free, losses = True, {}

        def predict(self, batch: dict) -> dict:
            clock[0] += len(batch["image"])
            return {}

    images = [{"image": torch.zeros(3, 4, 4)} for _ in range(8)]
    datamodule = SimpleNamespace(val_dataloader=lambda: DataLoader(images, batch_size=2),
                                 test_dataloader=lambda: DataLoader(images, batch_size=4))
    contexts = {f"{p}_step_context": nullcontext for p in ("train", "val", "test")}
    trainer = SimpleNamespace(datamodule=datamodule, precision_plugin=SimpleNamespace(**contexts), global_step=0,
                              accumulate_grad_batches=1, max_steps=0, max_epochs=0, num_training_batches=0,
                              limit_val_batches=None, limit_test_batches=None)
    module = SimpleNamespace(model=OneSecondAnImage(), device=torch.device("cpu"))
    found = phase_estimate.measure(trainer, module)
    assert found["detail"]["validation"] == {"batches": 4, "batch_s": 2.0, "load_s": 0.0}
    assert found["detail"]["test"] == {"batches": 2, "batch_s": 4.0, "load_s": 0.0}  # 4 images, not a val batch's 2
    assert found["seconds"]["test"] == round(2 * 4.0 + 8 * phase_estimate.METRICS_SECONDS_PER_ROW, 1)

    class HalfSecondToLoad(list):  # loading in this process (no workers): it adds to every batch's time
        def __getitem__(self, index):
            clock[0] += 0.5
            return super().__getitem__(index)

    datamodule.val_dataloader = lambda: DataLoader(HalfSecondToLoad(images), batch_size=2)
    found = phase_estimate.measure(trainer, module)
    assert found["detail"]["validation"] == {"batches": 4, "batch_s": 3.0, "load_s": 1.0}
    assert found["detail"]["test"] == {"batches": 2, "batch_s": 6.0, "load_s": 2.0}


def test_loading_adds_where_it_shares_the_computes_cores(monkeypatch):
    """In this process always; worker processes on a CPU only where there is no core for each beside the compute's
    threads; on a GPU the workers load while it computes."""
    from types import SimpleNamespace

    from pico_lab import phase_estimate

    monkeypatch.setattr(torch, "get_num_threads", lambda: 2)
    cpu, gpu = torch.device("cpu"), torch.device("cuda")
    for cores, workers, device, adds in ((2, 0, cpu, True), (2, 2, cpu, True), (16, 2, cpu, False),
                                          (2, 2, gpu, False), (2, 0, gpu, True)):
        monkeypatch.setattr(phase_estimate, "usable_cores", lambda cores=cores: cores)
        assert phase_estimate.loading_adds(SimpleNamespace(num_workers=workers), device) is adds, (cores, workers)


def test_auto_measures_only_where_the_measurement_is_a_small_share_of_the_run(monkeypatch, caplog):
    """estimate=auto: 3 training steps + 1 validation + 1 test batch measured against the run's training steps, one
    validation pass and the test pass; a training-free model measures its 2 evaluation batches only."""
    import logging
    from types import SimpleNamespace

    from pico_lab import phase_estimate

    images = list(range(40))
    datamodule = SimpleNamespace(val_dataloader=lambda: DataLoader(images, batch_size=10),   # 4 batches
                                 test_dataloader=lambda: DataLoader(images, batch_size=20))  # 2 batches
    calls = []
    monkeypatch.setattr(phase_estimate, "measure", lambda trainer, module: calls.append(1) or {
        "seconds": {}, "detail": {}})

    def trainer(max_steps: int) -> SimpleNamespace:
        return SimpleNamespace(datamodule=datamodule, world_size=1, global_step=0, accumulate_grad_batches=1,
                               max_steps=max_steps, max_epochs=-1, num_training_batches=8, limit_val_batches=1.0,
                               limit_test_batches=1.0)

    trained = SimpleNamespace(model=SimpleNamespace(training_free=False), device=torch.device("cpu"))
    fitted = SimpleNamespace(model=SimpleNamespace(training_free=True), device=torch.device("cpu"))
    assert phase_estimate.measured_and_run_batches(trainer(20), trained) == (5, 26.0)
    assert phase_estimate.measured_and_run_batches(trainer(200), trained) == (5, 206.0)
    assert phase_estimate.measured_and_run_batches(trainer(20), fitted) == (2, 6.0)
    with caplog.at_level(logging.INFO, logger="pico_lab.phase_estimate"):
        phase_estimate.PhaseEstimate().on_train_start(trainer(20), trained)  # 5 > 2.6
        assert not calls and "estimate: not measured, it would run 5 of this run's 26 batches" in caplog.text
        phase_estimate.PhaseEstimate().on_train_start(trainer(200), trained)  # 5 <= 20.6
        assert len(calls) == 1
        phase_estimate.PhaseEstimate(always=True).on_train_start(trainer(20), trained)  # estimate=true
        assert len(calls) == 2


def test_a_light_shift_split_triples_the_rows_the_metrics_read():
    """The top-level block, in_distribution + shifted, and the per-light blocks each read every test row once."""
    from types import SimpleNamespace

    split = SimpleNamespace(illumination_split=lambda: {"train": ["I01"], "heldout": ["I04"]})
    assert evaluated_rows(split, 4320) == 12960
    assert evaluated_rows(SimpleNamespace(illumination_split=lambda: None), 4320) == 4320
    assert evaluated_rows(SimpleNamespace(), 4320) == 4320
