"""anomalib's Dinomaly on our weights (bench extra): the encoder load is exact; the side-by-side rows."""

from __future__ import annotations

import pytest
import torch

from baselines.anomalib import dinomaly as anomalib_dinomaly
from pico_lab.backbones.imgfocus import Dinov2ViTS14ImgFocus, build_imgfocus_vit
from pico_lab.bench import inference_suite
from pico_lab.bench.timing import Repeats


@pytest.fixture(scope="module")
def anomalib_model() -> torch.nn.Module:
    pytest.importorskip("anomalib")
    return anomalib_dinomaly.build_anomalib_dinomaly()


def test_anomalib_encoder_tokens_equal_ours(anomalib_model: torch.nn.Module) -> None:
    ours = Dinov2ViTS14ImgFocus(layers=list(range(12)), precision="fp32")
    images = torch.rand(2, 3, 224, 224, generator=torch.Generator().manual_seed(0))
    normalised = (images - ours.mean) / ours.std
    vit = anomalib_model.encoder.feature_extractor
    with torch.no_grad():
        mine = ours(images)
        theirs = vit.forward_intermediates(
            normalised, indices=list(range(12)), norm=False, output_fmt="NLC", intermediates_only=True
        )
        used = anomalib_model.encoder(normalised)  # what DinomalyModel feeds its bottleneck: [CLS, patches]
        final_ours, final_theirs = build_imgfocus_vit().norm(mine[11]), vit.norm(theirs[11])
    errors = [(a - b).abs().max().item() for a, b in zip(mine, theirs)]
    assert all(t.shape == (2, 256, 384) for t in theirs)
    assert max(errors) < 1e-4, f"max |ours - anomalib| per block: {errors}"
    assert (final_ours - final_theirs).abs().max().item() < 1e-4  # the final (normed) tokens
    for i in anomalib_model.target_layers:
        assert used[f"blocks.{i}"].shape == (2, 257, 384)
        assert (used[f"blocks.{i}"][:, 1:] - mine[i]).abs().max().item() < 1e-4


def test_anomalib_forward_gives_a_map_and_a_score(anomalib_model: torch.nn.Module) -> None:
    assert not anomalib_model.training
    images = torch.rand(2, 3, 224, 224, generator=torch.Generator().manual_seed(1))
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        out = anomalib_model(images)
    assert out.anomaly_map.shape == (2, 1, 224, 224) and out.pred_score.shape == (2,)
    assert torch.isfinite(out.anomaly_map.float()).all() and torch.isfinite(out.pred_score.float()).all()


def test_anomalib_rows(anomalib_model: torch.nn.Module, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(anomalib_dinomaly, "build_anomalib_dinomaly", lambda cache_dir=None: anomalib_model)
    images = torch.rand(2, 3, 224, 224, generator=torch.Generator().manual_seed(2))
    label, fns = inference_suite.anomalib_functions(cache_dir=None)
    speeds = inference_suite.best_throughputs(fns, images, repeats=1, rounds=2)
    rows = inference_suite.anomalib_rows(label, {**speeds, "dinomaly": 10.0}, size=224)
    assert len(rows) == 4 and all(r["suite"] == "inference" and r["value"] > 0 for r in rows)
    assert rows[2]["value"] == pytest.approx(rows[0]["value"] / rows[1]["value"], rel=0.05, abs=1e-3)
    assert rows[3]["value"] == pytest.approx(10.0 / rows[0]["value"], rel=0.05, abs=1e-3)


def test_slow_inference_rows_are_not_rounded_to_zero() -> None:
    # emulated bf16 on a busy AVX2 host: 0.03 img/s must stay 0.03, not 0.0
    speeds = {"anomalib": 0.03, "anomalib_encoder": 0.06, "dinomaly": 0.045}
    rows = inference_suite.anomalib_rows("anomalib", speeds, size=224)
    assert [r["value"] for r in rows] == [0.03, 0.06, 0.5, 1.5]


def test_best_throughputs_times_every_function_in_every_round() -> None:
    calls: list[str] = []
    fns = {name: (lambda x, n=name: calls.append(n)) for name in ("a", "b")}
    speeds = inference_suite.best_throughputs(fns, torch.zeros(4, 1), repeats=2, rounds=3)
    assert calls == ["a", "b"] + (["a", "a", "b", "b"] * 3)  # warm-up, then rounds alternate
    assert set(speeds) == {"a", "b"} and all(s > 0 for s in speeds.values())


def test_missing_anomalib_gives_no_functions(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(anomalib_dinomaly, "anomalib_available", lambda: False)
    assert inference_suite.anomalib_functions(cache_dir=None) is None


def test_anomalib_dinomaly_trains_through_our_module_on_16_images(tmp_path) -> None:
    """model=anomalib_dinomaly: anomalib's loss on the whole paired batch, only bottleneck + decoder move,
    anomalib's optimiser and schedule from protocol=official, maps at the mask size."""
    pytest.importorskip("anomalib")
    from hydra.utils import instantiate

    from pico_lab.configs import compose_config
    from pico_lab.models.module import AnomalyModule

    cfg = compose_config(["model=anomalib_dinomaly", "protocol=official", f"paths.output_dir={tmp_path}",
                          "trainer.max_steps=200"])
    module = AnomalyModule(instantiate(cfg.model, _convert_="all"), instantiate(cfg.optimizer),
                           instantiate(cfg.scheduler), **cfg.module)
    assert module.gradient_clip_norm == 0.1
    module._step_budget = lambda: 200
    optim = module.configure_optimizers()
    optimizer, scheduler = optim["optimizer"], optim["lr_scheduler"]["scheduler"]
    assert type(optimizer).__name__ == "StableAdamW" and optimizer.param_groups[0]["lr"] == 0.0  # warm-up from 0
    model = module.model
    generator = torch.Generator().manual_seed(0)
    batch = {"image": torch.rand(8, 3, 56, 56, generator=generator), "path": [f"a{i}" for i in range(8)],
             "pair": {"image": torch.rand(8, 3, 56, 56, generator=generator), "path": [f"b{i}" for i in range(8)]}}
    seen = []
    model.model.register_forward_pre_hook(lambda m, args: seen.append(args[0].shape[0]))
    frozen = {k: v.clone() for k, v in model.model.encoder.state_dict().items()}
    decoder = [p.clone() for p in model.model.decoder.parameters()]
    model.train()
    for _ in range(3):
        scheduler.step()
    loss = model.compute_losses(batch, step=3)["anomalib"]
    loss.backward()
    optimizer.step()
    assert seen == [16] and torch.isfinite(loss)
    assert all(torch.equal(v, model.model.encoder.state_dict()[k]) for k, v in frozen.items())
    assert any(not torch.equal(a, b) for a, b in zip(decoder, model.model.decoder.parameters()))
    model.eval()
    out = model.predict({"image": batch["image"][:2], "mask": torch.zeros(2, 1, 64, 64)})
    assert out["anomaly_map"].shape == (2, 1, 64, 64) and out["pred_score"].shape == (2,)


def test_training_rows_compare_ours_and_anomalib_in_one_run(tmp_path) -> None:
    pytest.importorskip("anomalib")
    from omegaconf import OmegaConf

    from pico_lab.backbones.weights import default_cache_dir
    from pico_lab.bench.training_suite import anomalib_training_rows

    cfg = OmegaConf.create({"paths": {"output_dir": str(tmp_path), "cache_dir": str(default_cache_dir())},
                            "bench": {"rounds": 3}})
    rows = anomalib_training_rows(cfg, n_batches=1, batch_size=2)
    names = [r["name"] for r in rows]
    assert len(rows) == 5 and all(r["suite"] == "training" and r["value"] > 0 for r in rows)
    assert any("anomalib (median of 3 rounds)" in n for n in names)
    ratio, ours, theirs = rows[3]["value"], rows[0]["value"], rows[2]["value"]
    # the ratio is of the unrounded medians; the samples/s rows are rounded to 0.1 (± 0.05 each), which at a
    # few samples/s (two workers, one thread each) moves their quotient by several per cent
    assert (ours - 0.05) / (theirs + 0.05) - 1e-3 <= ratio <= (ours + 0.05) / (theirs - 0.05) + 1e-3



def test_best_throughputs_stops_timing_a_settled_function(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = [0.0]
    durations = {"steady": [0.0] + [1.0] * 9, "noisy": [0.0, 1.0, 2.0, 1.3, 1.02]}  # warm-up call first

    def timed(name: str):
        def call(x) -> None:
            clock[0] += durations[name].pop(0)

        return call

    monkeypatch.setattr(inference_suite.time, "perf_counter", lambda: clock[0])
    speeds = inference_suite.best_throughputs(
        {name: timed(name) for name in durations}, torch.zeros(1, 1), 1, Repeats(2, 5, 0.05)
    )
    # steady agrees after its 2 rounds and leaves; noisy goes on until a second round confirms its best (1.02)
    assert len(durations["steady"]) == 10 - 3 and durations["noisy"] == []
    assert speeds == {"steady": 1.0, "noisy": 1.0}
