"""Suite ``training_scale``: how training cost grows with work, linear (LA3) against softmax attention.

The PiCo pipeline with its LA3 decoder and the same pipeline with the softmax-attention decoder
(``stage/decoder@model.decoder=softmax_attention``), trained as in the ``training`` suite (the run's
precision, one AdamW step per batch, Stage I frozen), on synthetic batches:

- more data: training over 1×, 2×, 4× a base number of batches (``base_batches`` of ``batch_size`` images at
  ``data_size`` px) without the feature cache, so every batch runs the frozen encoder too. One pass over the
  largest multiple is timed batch by batch; the time of k× data is that of its first k × ``base_batches``
  batches (a shorter pass is the same batches cut earlier, so timing it again would only repeat them).
  Seconds, ms/sample and time(4×) / time(1×): ≈ 4 is linear in the amount of data.
- more tokens: one training step per image at ``sizes`` px (224 → 448: 256 → 1024 tokens, 4× per
  image), the whole step and the bottleneck + decoder alone (encoder features precomputed), with
  the time ratio per sample. Linear attention is O(N) in tokens (≈ 4×); softmax attention's
  O(N²) part shows as a larger ratio, clearest in the decoder-alone rows (the ViT encoder is
  softmax attention in both pipelines).

Settings under ``bench.training_scale`` (config.yaml).
"""

from __future__ import annotations

from omegaconf import DictConfig

from pico_lab.bench import run_precision
from pico_lab.bench.inference_suite import _model
from pico_lab.bench.training_suite import (
    _batches,
    _decoder_only,
    _epoch,
    _for_training,
    _losses,
    _precompute_features,
)
from pico_lab.registry import register

DECODERS = (
    ("pico (LA3, linear attention)", ["model=pico"]),
    ("pico with softmax-attention decoder", ["model=pico", "stage/decoder@model.decoder=softmax_attention"]),
)


def _row(name: str, value: float, unit: str, digits: int = 1) -> dict:
    return {"suite": "training_scale", "name": name, "value": round(value, digits), "unit": unit}


def _batch_seconds(model, optimizer, batches: list[dict], precision: str) -> list[float]:
    """Seconds of each training step of one pass over ``batches`` (one AdamW step per batch, in order)."""
    return [len(batch["path"]) / _epoch(model, optimizer, [batch], _losses, precision) for batch in batches]


def _data_rows(model, optimizer, settings, label: str, precision: str) -> list[dict]:
    base, batch_size, size = int(settings.base_batches), int(settings.batch_size), int(settings.data_size)
    multiples = [int(k) for k in settings.data_multiples]
    model.input_size = size
    batches = _batches(base * max(multiples), batch_size, size)
    _epoch(model, optimizer, batches[:1], _losses, precision)  # warm-up
    steps = _batch_seconds(model, optimizer, batches, precision)
    rows, seconds = [], {}
    for k in multiples:
        n = base * k * batch_size
        seconds[k] = sum(steps[: base * k])
        what = f"{label}: training pass over {k}× data ({base * k} batches of {batch_size}, {size} px)"
        rows += [_row(f"{what}, time", seconds[k], "s", 2), _row(f"{what}, per sample", 1000 * seconds[k] / n, "ms")]
    lo, hi = min(multiples), max(multiples)
    unit = f"ratio ({hi // lo} = linear in data)"
    rows.append(_row(f"{label}: training time {hi}× data / {lo}× data", seconds[hi] / seconds[lo], unit, 2))
    return rows


def _token_rows(model, optimizer, settings, label: str, precision: str) -> list[dict]:
    n_batches, batch_size = int(settings.token_batches), int(settings.token_batch_size)
    sizes = [int(s) for s in settings.sizes]
    rows, per_sample, tokens = [], {}, {}
    for size in sizes:
        model.input_size = size  # nothing in the pipeline depends on the size but this resize target
        batches = _batches(n_batches, batch_size, size)
        _epoch(model, optimizer, batches[:1], _losses, precision)  # warm-up at this size
        whole = 1000 / _epoch(model, optimizer, batches, _losses, precision)
        _precompute_features(model, batches)
        alone = 1000 / _epoch(model, optimizer, batches, _decoder_only, precision)
        per_sample[size] = {"whole step": whole, "bottleneck + decoder alone": alone}
        grid_h, grid_w = model.backbone.grid(size, size)
        tokens[size] = grid_h * grid_w
        what = f"{label}: training step at {size} px ({tokens[size]} tokens)"
        rows += [_row(f"{what}, {part}", value, "ms/sample") for part, value in per_sample[size].items()]
    lo, hi = min(sizes), max(sizes)
    token_ratio = tokens[hi] / tokens[lo]
    for part in ("whole step", "bottleneck + decoder alone"):
        rows.append(
            _row(
                f"{label}: training time per sample {hi} px / {lo} px ({token_ratio:g}× tokens), {part}",
                per_sample[hi][part] / per_sample[lo][part],
                f"ratio ({token_ratio:g} = linear in tokens)",
                2,
            )
        )
    return rows


@register("bench", "training_scale")
def training_scale(cfg: DictConfig) -> list[dict]:
    settings = cfg.bench.training_scale
    precision = run_precision(cfg)
    data_rows: list[dict] = []
    token_rows: list[dict] = []
    for label, overrides in DECODERS:
        model = _model(cfg, overrides)
        model.use_feature_cache = False  # every pass pays the encoder, as a first epoch does
        optimizer = _for_training(model)
        data_rows += _data_rows(model, optimizer, settings, label, precision)
        token_rows += _token_rows(model, optimizer, settings, label, precision)
    return data_rows + token_rows
