"""Schedules relative to the budget, the WSD schedule, equal data per step, the learning-curve task."""

from __future__ import annotations

import json
import math

import pytest
import torch
from hydra.utils import instantiate
from test_data_m2ad import make_m2ad
from torch import nn

from baselines.msflow.schedule import warmup_multistep
from baselines.msflow.standardize import ChannelStandardizer
from pico_lab.configs import compose_config
from pico_lab.data.m2ad import M2ADDataModule
from pico_lab.models.base import AnomalyModel
from pico_lab.models.module import AnomalyModule
from pico_lab.models.schedules import fraction_to_steps, warm_cosine, warmup_stable_decay
from pico_lab.tasks.learning_curve import branch_start
from plugins.losses.global_cosine_hm import GlobalCosineHardMining


def factors(scheduler, steps) -> list[float]:
    return [scheduler.lr_lambdas[0](s) for s in steps]


def optimizer() -> torch.optim.Optimizer:
    return torch.optim.SGD([nn.Parameter(torch.zeros(1))], lr=1.0)


# ------------------------------------------------------------------------------------ fractions -> steps
@pytest.mark.parametrize("budget, warmup, ramp", [(200, 2, 20), (800, 8, 80), (10_000, 100, 1000)])
def test_official_fractions_become_the_official_counts_at_the_official_budget(budget, warmup, ramp):
    assert fraction_to_steps(0.01, budget) == warmup and fraction_to_steps(0.1, budget) == ramp
    schedule = warm_cosine(optimizer(), total_steps=budget, warmup_fraction=0.01)
    before_end = factors(schedule, [warmup - 1, warmup])
    assert before_end[0] == pytest.approx(1.0) and before_end[1] == pytest.approx(1.0)  # warm-up ends at its step
    assert factors(schedule, [0])[0] == pytest.approx(1 / warmup)
    assert factors(schedule, [budget])[0] == pytest.approx(0.1)
    loss = GlobalCosineHardMining(ramp_fraction=0.1)
    loss.schedule_steps = budget
    assert loss.p_at(ramp // 2) == pytest.approx(0.45) and loss.p_at(ramp) == pytest.approx(0.9)


def test_msflow_milestones_are_fractions_of_the_budget():
    schedule = warmup_multistep(optimizer(), total_steps=200)
    assert factors(schedule, [0, 24, 139, 140, 179, 180]) == pytest.approx(
        [0.1, 1.0, 1.0, 0.33, 0.33, 0.33**2]
    )


def test_fraction_outside_unit_interval_is_an_error():
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        fraction_to_steps(1.5, 100)


class _Tiny(AnomalyModel):
    def __init__(self) -> None:
        super().__init__({"cosine": GlobalCosineHardMining(ramp_fraction=0.1)})
        self.weight = nn.Parameter(torch.ones(1))


@pytest.mark.parametrize("schedule_steps, ramp", [(None, 20), (3200, 320)])
def test_module_fills_every_schedule_from_the_budget_or_the_horizon(schedule_steps, ramp):
    scheduler = instantiate({"_target_": "pico_lab.models.schedules.warmup_stable_decay", "_partial_": True,
                             "total_steps": None, "stop_step": None, "warmup_fraction": 0.01,
                             "decay_fraction": 0.1})
    module = AnomalyModule(_Tiny(), optimizer=lambda params: torch.optim.SGD(params, lr=1.0),
                           scheduler=scheduler, schedule_steps=schedule_steps)
    module._step_budget = lambda: 200
    schedule = module.configure_optimizers()["lr_scheduler"]["scheduler"]
    loss = module.model.losses["cosine"]
    assert loss.schedule_steps == (schedule_steps or 200) and loss.ramp_steps() == ramp
    # the decay always ends where this run stops (step 200), whatever the horizon
    assert factors(schedule, [179])[0] == pytest.approx(1.0) and factors(schedule, [199])[0] == pytest.approx(0.1)


# ----------------------------------------------------------------------------------------------- WSD
def test_wsd_value_before_its_decay_does_not_depend_on_where_the_run_stops():
    horizon = 3200
    longest = warmup_stable_decay(optimizer(), total_steps=horizon, warmup_fraction=0.01, decay_fraction=0.1)
    for stop in (200, 400, 800, 1600):
        short = warmup_stable_decay(optimizer(), total_steps=horizon, warmup_fraction=0.01, decay_fraction=0.1,
                                    stop_step=stop)
        start = branch_start(stop, 0.1)
        steps = list(range(start))
        assert factors(short, steps) == factors(longest, steps), stop
        decay = factors(short, range(start, stop))
        assert all(a > b for a, b in zip(decay, decay[1:])) and decay[-1] == pytest.approx(0.1)
    assert factors(longest, [0, 31, 32, 2879])[:3] == pytest.approx([1 / 32, 1.0, 1.0])
    assert factors(longest, [2879])[0] == pytest.approx(1.0) and factors(longest, [2880])[0] < 1.0


# ---------------------------------------------------------------------------------- data per step
METHODS = {  # model: overrides that keep one real step fast on 2 cores (real weights, small inputs)
    "dinomaly": [],
    "pico": [],
    "inpformer": [],
    "rdpp": ["model.input_size=64"],
    "msflow": ["model.input_size=64"],
}


@pytest.fixture(scope="module")
def paired_batch(tmp_path_factory) -> dict:
    # 3 views x 4 lights per object (PiCo-Sim has more): enough partners outside any batch of 8 anchors
    root = make_m2ad(tmp_path_factory.mktemp("m2ad") / "M2AD", classes=("Cube", "Ring"), good=9, ng=2,
                     lights=("I01", "I02", "I03", "I04"))
    dm = M2ADDataModule(str(root), image_size=56, mask_size=56, batch_size=16, num_workers=0,
                        val_fraction=0.2, pairs="mixed")
    dm.setup("fit")
    return next(iter(dm.train_dataloader()))


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(METHODS))
def test_every_method_reads_16_distinct_images_per_step(name, paired_batch, tmp_path):
    assert len(paired_batch["image"]) == 8 and len(paired_batch["pair"]["image"]) == 8
    torch.manual_seed(0)
    cfg = compose_config([f"model={name}", f"paths.output_dir={tmp_path}", *METHODS[name]])
    model = instantiate(cfg.model, _convert_="all")
    model.set_schedule_steps(100)
    model.prepare([paired_batch])
    seen = []
    model.register_forward_pre_hook(lambda module, args: seen.append(list(args[0]["path"])))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        terms = model.compute_losses(paired_batch, step=1)
    assert all(math.isfinite(float(v.detach())) for v in terms.values())
    assert len(seen[0]) == 16 and len(set(seen[0])) == 16, f"{name} read {len(set(seen[0]))} distinct images"


# -------------------------------------------------------------------------------- MSFlow standardisation
def test_msflow_standardisation_is_invertible_and_fitted_on_the_given_batches():
    generator = torch.Generator().manual_seed(0)
    train = [[8 * torch.randn(4, 3, 5, 5, generator=generator) + 2, torch.randn(4, 2, 3, 3, generator=generator)]
             for _ in range(3)]
    other = [[torch.randn(4, 3, 5, 5, generator=generator) - 50, torch.randn(4, 2, 3, 3, generator=generator)]]
    standardizer = ChannelStandardizer([3, 2])
    assert not bool(standardizer.fitted)
    standardizer.fit(iter(train))
    pooled = torch.cat([b[0] for b in train]).transpose(0, 1).flatten(1)
    assert torch.allclose(standardizer.mean0, pooled.mean(1), atol=1e-5)
    assert torch.allclose(standardizer.std0, pooled.std(1, unbiased=False), atol=1e-4)
    out = standardizer(train[0])
    assert out[0].abs().mean() < 2 and torch.allclose(standardizer.inverse(out)[0], train[0][0], atol=1e-4)
    mean_before = standardizer.mean0.clone()
    standardizer(other[0])  # applying it never refits
    assert torch.equal(standardizer.mean0, mean_before)


def test_msflow_prepare_fits_on_training_batches_once(paired_batch, tmp_path):
    cfg = compose_config(["model=msflow", f"paths.output_dir={tmp_path}", "model.input_size=64"])
    model = instantiate(cfg.model, _convert_="all")
    model.prepare([paired_batch])
    fitted = model.standardizer.mean0.clone()
    assert bool(model.standardizer.fitted) and fitted.abs().sum() > 0
    model.prepare([{**paired_batch, "image": paired_batch["image"] * 0.1, "pair": None}])
    assert torch.equal(model.standardizer.mean0, fitted), "a resumed run keeps the checkpoint's statistics"


# --------------------------------------------------------------------------------- learning curve
@pytest.mark.slow
def test_learning_curve_runs_resumes_and_writes_its_table(cli, tmp_path):
    args = ["+experiment=learning_curve", "hydra.sweeper.params.model=toy", "data=synthetic", "~model.cache_storage",
            "~data.image_size", "learning_curve.budgets=[4,8]", "trainer.precision=32-true",
            f"hydra.sweep.dir={tmp_path}"]
    first = cli(*args)
    assert first.returncode == 0, first.stderr[-3000:]
    (job,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    table = (job / "learning_curve.csv").read_text().splitlines()
    assert table[0].startswith("steps,O-AUROC,I-AUROC,AUPRO,val_loss") and len(table) == 3
    assert (job / "main" / "checkpoints" / "step_00003.ckpt").is_file()  # branch of 4 leaves at 4 - 0.1 x 4
    assert (job / "main" / "checkpoints" / "step_00007.ckpt").is_file()
    point = json.loads((job / "steps_00008" / "point.json").read_text())
    assert math.isfinite(point["val_loss"]) and point["train_s"] > 0
    assert not (job / "steps_00008" / "predictions").exists()
    stamp = (job / "main" / "checkpoints" / "step_00007.ckpt").stat().st_mtime_ns
    again = cli(*args)  # a rerun into the same directory trains nothing again
    assert again.returncode == 0, again.stderr[-3000:]
    assert (job / "main" / "checkpoints" / "step_00007.ckpt").stat().st_mtime_ns == stamp
    assert (job / "learning_curve.csv").read_text().splitlines() == table


@pytest.mark.slow
def test_learning_curve_refuses_a_horizon_dependent_schedule(cli, tmp_path):
    result = cli("+experiment=learning_curve", "hydra.sweeper.params.model=toy", "data=synthetic",
                 "~model.cache_storage", "~data.image_size", "scheduler._target_=pico_lab.models.schedules.warm_cosine",
                 "hydra.mode=RUN", f"hydra.run.dir={tmp_path}")
    assert result.returncode != 0 and "warmup_stable_decay" in result.stdout + result.stderr
