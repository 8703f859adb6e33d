"""Suite ``training``: training samples/s of PiCo and Dinomaly with and without the feature cache.

Same batch (8 images at 224 px), same precision (the run's, :func:`pico_lab.bench.run_precision`: where it is
bf16, bf16 autocast for the trainable part and the encoder in its own bf16), one optimiser step per batch.
With the cache, passes after the first should cost what a bottleneck + decoder step alone costs (the "decoder
only" row: features precomputed).

With the ``bench`` extra, anomalib 2.7's Dinomaly (``model=anomalib_dinomaly``: its bottleneck, decoder and
loss on our ViT-S/14 weights) trains on the same batches in the same run, at the same precision: interleaved rounds
(ours without the cache, ours with a warm cache, anomalib's; at least ``bench.min_repeats``, until the last ones
agree within ``bench.spread``, at most ``bench.rounds``), the median of each; one optimiser
(``torch.optim.AdamW``) for both, so only the models differ.
"""

from __future__ import annotations

import statistics
import time

import torch
from omegaconf import DictConfig

from pico_lab.bench import autocast, run_precision
from pico_lab.bench.timing import Repeats
from pico_lab.registry import register


def _batches(n_batches: int, batch_size: int, size: int) -> list[dict]:
    generator = torch.Generator().manual_seed(0)
    batches = []
    for b in range(n_batches):
        paths = [f"bench://{b}/{i}" for i in range(batch_size)]
        batches.append(
            {
                "image": torch.rand(batch_size, 3, size, size, generator=generator),
                "mask": torch.zeros(batch_size, 1, 256, 256),
                "path": paths,
                "category": ["bench"] * batch_size,
                "object": [f"o{b}"] * batch_size,
                "view": ["A000", "A030"] * (batch_size // 2),
                "illumination": ["I01"] * batch_size,
            }
        )
    return batches


def _epoch(model, optimizer, batches: list[dict], step_fn, precision: str) -> float:
    start = time.perf_counter()
    for batch in batches:
        with autocast(precision):
            loss = sum(step_fn(model, batch).values())
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return sum(len(b["path"]) for b in batches) / (time.perf_counter() - start)


def _losses(model, batch: dict) -> dict:
    """One training step's weighted losses (the pipeline's own ``compute_losses``)."""
    return model.compute_losses(batch, 0)


def _for_training(model) -> torch.optim.Optimizer:
    """Train mode, Stage I frozen (as after its pre-training); the optimiser of the trainable stages."""
    if hasattr(model, "photometric"):
        model.photometric.requires_grad_(False)
    model.train()
    return torch.optim.AdamW(model.trainable_parameters(), lr=1e-4)


def _precompute_features(model, batches: list[dict]) -> None:
    """Encoder features of each batch (images at the model's input size) for :func:`_decoder_only`."""
    with torch.no_grad():
        for b in batches:
            b["_features"] = model.encoder.split(model.encoder(model.photometric(b["image"])))


def _decoder_only(model, batch):
    """Losses from precomputed encoder features: the bottleneck + decoder step alone."""
    fused, groups = batch["_features"]
    latent = model.bottleneck(fused)
    from pico_lab.models.pipeline import fuse

    outputs = {
        "latent": latent,
        "encoder_groups": groups,
        "decoder_groups": fuse(model.decoder(latent), model.decoder_groups),
    }
    return {name: loss.weight * loss(outputs, batch, 0) for name, loss in model.losses.items()}


@register("bench", "training")
def training_throughput(cfg: DictConfig) -> list[dict]:
    from pico_lab.bench.inference_suite import _model

    n_batches, batch_size = int(cfg.bench.train_batches), 8
    precision = run_precision(cfg)
    rows, dinomaly = [], None
    for name in cfg.bench.get("train_models", ["pico", "dinomaly"]):
        model = _model(cfg, [f"model={name}"])
        optimizer = _for_training(model)
        if name == "dinomaly":
            dinomaly = model, optimizer  # the anomalib comparison goes on with it
        batches = _batches(n_batches, batch_size, 224)
        _epoch(model, optimizer, batches[:1], _losses, precision)  # warm-up
        model.use_feature_cache = False
        no_cache = _epoch(model, optimizer, batches, _losses, precision)
        model.use_feature_cache = True
        first = _epoch(model, optimizer, batches, _losses, precision)
        cached = _epoch(model, optimizer, batches, _losses, precision)
        _precompute_features(model, batches)
        alone = _epoch(model, optimizer, batches, _decoder_only, precision)
        for label, value in (
            ("no cache", no_cache),
            ("cache, first epoch", first),
            ("cache, later epochs", cached),
            ("bottleneck + decoder alone", alone),
        ):
            rows.append(
                {"suite": "training", "name": f"{name}: {label}", "value": round(value, 1), "unit": "samples/s"}
            )
        rows.append(
            {
                "suite": "training",
                "name": f"{name}: cached / decoder-alone time per sample",
                "value": round(alone / cached, 3),
                "unit": "ratio (target ≤ 1.10)",
            }
        )
    return rows + anomalib_training_rows(cfg, n_batches, batch_size, dinomaly)


def anomalib_training_rows(
    cfg: DictConfig, n_batches: int, batch_size: int, trained: tuple | None = None
) -> list[dict]:
    """Ours (Dinomaly, without and with the feature cache) against anomalib's Dinomaly, interleaved rounds.

    ``trained``: (model, optimiser) of our Dinomaly as the rows above left them (stepped on the same batches, its
    feature cache filled), so it is neither built nor warmed up again; ``None`` builds one and fills its cache."""
    from baselines.anomalib.dinomaly import AnomalibDinomaly, anomalib_available
    from pico_lab.bench.inference_suite import _model

    if not anomalib_available():
        return []
    precision = run_precision(cfg)
    batches = _batches(n_batches, batch_size, 224)
    if trained is None:
        ours = _model(cfg, ["model=dinomaly"])
        trained = ours, _for_training(ours)
        ours.use_feature_cache = True
        _epoch(*trained, batches, _losses, precision)  # fills the cache (and warms up)
    ours, optimizer = trained
    theirs = AnomalibDinomaly(input_size=224, cache_dir=cfg.paths.cache_dir)
    optimizers = {"ours": optimizer, "anomalib": _for_training(theirs)}
    _epoch(theirs, optimizers["anomalib"], batches[:1], _losses, precision)
    timed: dict[str, list[float]] = {"ours, no cache": [], "ours, cache": [], "anomalib": []}
    base = Repeats.from_cfg(cfg)  # a median needs 3 rounds: at least 3, at most bench.rounds
    rule = Repeats(max(3, base.min_repeats), max(3, base.min_repeats, int(cfg.bench.rounds)), base.spread)
    while not all(rule.settled([1 / v for v in values]) for values in timed.values()):
        ours.use_feature_cache = False
        timed["ours, no cache"].append(_epoch(ours, optimizers["ours"], batches, _losses, precision))
        ours.use_feature_cache = True
        timed["ours, cache"].append(_epoch(ours, optimizers["ours"], batches, _losses, precision))
        timed["anomalib"].append(_epoch(theirs, optimizers["anomalib"], batches, _losses, precision))
    median = {k: statistics.median(v) for k, v in timed.items()}
    rows = [
        {
            "suite": "training",
            "name": f"Dinomaly vs anomalib 2.7: {label} (median of {len(timed[label])} rounds)",
            "value": round(value, 1),
            "unit": "samples/s",
        }
        for label, value in median.items()
    ]
    for label, target in (("ours, no cache", "≥ 1.0"), ("ours, cache", "≥ 1.5")):
        rows.append(
            {
                "suite": "training",
                "name": f"Dinomaly vs anomalib 2.7: {label} / anomalib",
                "value": round(median[label] / median["anomalib"], 3),
                "unit": f"ratio (target {target})",
            }
        )
    return rows
