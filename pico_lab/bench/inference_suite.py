"""Suite ``inference``: pipeline vs encoder images/s, cost vs image size.

``inference``: the same batch (8 images), size (224 px) and precision (the run's, :func:`pico_lab.bench.run_precision`:
the encoder at it, bf16 autocast for the rest where it is bf16) for the encoder's full forward (all 12 ViT blocks)
and for the whole PiCo and
Dinomaly pipelines (Stage I, encoder to block 9, bottleneck, 8 decoder blocks, map at 256 px,
Gaussian, top-1 % score). The ratio pipeline / encoder is the target (anomalib: 0.53 here; ≥ 0.6).
Side by side, same images and autocast: anomalib's own Dinomaly (``DinomalyModel``, eval: map and
score) on the same weights, its encoder alone, their ratio and ours / anomalib's
(:mod:`baselines.anomalib.dinomaly`; optional extra ``bench``, else one row says it is missing).
Then inference ms/image at 224, 322 (320 rounded to the patch) and 448 px for linear (LA3,
Dinomaly) and softmax decoders. Every figure is the best of interleaved rounds that time the compared functions in
turn (:func:`best_throughputs`; ``bench.calls_per_round`` calls each at 224 px, one at the other sizes), so the ratios
compare like with like; a function leaves the rounds once its fastest ``bench.min_repeats`` agree within
``bench.spread`` (:mod:`pico_lab.bench.timing`).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig
from timm.data import IMAGENET_DEFAULT_MEAN, IMAGENET_DEFAULT_STD

from pico_lab.bench import autocast, rate, run_precision
from pico_lab.bench.timing import Repeats
from pico_lab.registry import register


def best_throughputs(
    fns: dict[str, Callable], images: torch.Tensor, repeats: int, rounds: int | Repeats, precision: str = "fp32"
) -> dict[str, float]:
    """Images/s of each function: the best of the rounds, each timing the functions in turn (``repeats`` calls).

    ``rounds``: a fixed count, or a :class:`~pico_lab.bench.timing.Repeats` rule under which a function leaves the
    rounds once its fastest rounds agree (a noisy one does not make the settled ones run again). Interleaving makes
    the ratios robust on a shared machine: a slow spell of the host hits the numerator and the denominator of a
    ratio alike instead of one of them (measured one after the other, the encoder alone once ran at 19 img/s
    against 33-37 img/s in the same process minutes later).
    """
    rule = rounds if isinstance(rounds, Repeats) else Repeats(int(rounds), int(rounds), 0.0)
    seconds: dict[str, list[float]] = {name: [] for name in fns}
    with torch.no_grad(), autocast(precision):
        for fn in fns.values():
            fn(images)  # warm-up
        while not all(rule.settled(s) for s in seconds.values()):
            for name, fn in fns.items():
                if seconds[name] and rule.settled(seconds[name]):
                    continue  # settled: its best round stays, the others go on
                start = time.perf_counter()
                for _ in range(repeats):
                    fn(images)
                seconds[name].append(time.perf_counter() - start)
    return {name: repeats * images.shape[0] / min(s) for name, s in seconds.items()}


def _model(cfg: DictConfig, overrides: list[str]):
    from pico_lab.configs import compose_config

    composed = compose_config(  # at the run's precision; an explicit override in ``overrides`` still wins
        [
            f"precision={run_precision(cfg)}",
            *overrides,
            f"paths.output_dir={cfg.paths.output_dir}",
            f"paths.cache_dir={cfg.paths.cache_dir}",
        ]
    )
    return instantiate(composed.model, _convert_="all").eval()


def anomalib_functions(cache_dir: str | None) -> tuple[str, dict[str, Callable]] | None:
    """anomalib's Dinomaly (eval: map + score) and its encoder as functions of raw [0, 1] images; ``None``
    when anomalib is not installed. anomalib normalises in its PreProcessor, outside the torch model; our
    pipelines normalise inside, so the ImageNet normalisation is timed here too."""
    from baselines.anomalib import dinomaly as adapter

    if not adapter.anomalib_available():
        return None
    from importlib.metadata import version

    model = adapter.build_anomalib_dinomaly(cache_dir)
    mean = torch.tensor(IMAGENET_DEFAULT_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_DEFAULT_STD).view(1, 3, 1, 1)
    return f"anomalib {version('anomalib')} Dinomaly", {
        "anomalib": lambda x: model((x - mean) / std).anomaly_map,
        "anomalib_encoder": lambda x: model.encoder((x - mean) / std),
    }


def anomalib_rows(label: str, speeds: dict[str, float], size: int) -> list[dict]:
    """Rows for anomalib's Dinomaly from ``speeds`` (keys ``anomalib``, ``anomalib_encoder``, ``dinomaly``)."""
    full, encoder = speeds["anomalib"], speeds["anomalib_encoder"]
    return [
        {
            "suite": "inference",
            "name": f"{label} full forward (eval: map + score), {size} px",
            "value": rate(full),
            "unit": "img/s",
        },
        {
            "suite": "inference",
            "name": f"{label} encoder forward (all 12 blocks run; tokens of 2..9), {size} px",
            "value": rate(encoder),
            "unit": "img/s",
        },
        {
            "suite": "inference",
            "name": f"{label} / its encoder",
            "value": round(full / encoder, 3),
            "unit": "ratio (earlier here: 0.53)",
        },
        {
            "suite": "inference",
            "name": f"dinomaly pipeline / {label}",
            "value": round(speeds["dinomaly"] / full, 3),
            "unit": "speed ratio (> 1: ours faster)",
        },
    ]


@register("bench", "inference")
def inference_throughput(cfg: DictConfig) -> list[dict]:
    repeats, batch, precision = int(cfg.bench.calls_per_round), 8, run_precision(cfg)
    rounds = Repeats.from_cfg(cfg)
    generator = torch.Generator().manual_seed(0)
    images = torch.rand(batch, 3, 224, 224, generator=generator)
    from pico_lab.backbones.imgfocus import Dinov2ViTS14ImgFocus

    mask = torch.zeros(batch, 1, 256, 256)
    fns: dict[str, Callable] = {
        "encoder": Dinov2ViTS14ImgFocus(layers=list(range(12)), precision=precision, cache_dir=cfg.paths.cache_dir)
    }
    for name in ("pico", "dinomaly"):
        model = _model(cfg, [f"model={name}"])
        fns[name] = lambda x, m=model: m.predict({"image": x, "mask": mask})
    anomalib = anomalib_functions(cfg.paths.cache_dir)
    if anomalib is not None:
        fns.update(anomalib[1])
    speeds = best_throughputs(fns, images, repeats, rounds, precision)
    rows = [
        {
            "suite": "inference",
            "name": f"encoder full forward (12 blocks), 224 px, best of {rounds.min_repeats}-{rounds.max_repeats} "
            "interleaved rounds",
            "value": rate(speeds["encoder"]),
            "unit": "img/s",
        }
    ]
    for name in ("pico", "dinomaly"):
        rows += [
            {
                "suite": "inference",
                "name": f"{name} pipeline, 224 px",
                "value": rate(speeds[name]),
                "unit": "img/s",
            },
            {
                "suite": "inference",
                "name": f"{name} / encoder",
                "value": round(speeds[name] / speeds["encoder"], 3),
                "unit": "ratio (target ≥ 0.6; anomalib 0.53)",
            },
        ]
    if anomalib is None:
        from baselines.anomalib.dinomaly import INSTALL_HINT

        rows.append({"suite": "inference", "name": f"anomalib not installed ({INSTALL_HINT})", "value": "-"})
    else:
        rows += anomalib_rows(anomalib[0], speeds, images.shape[-1])
    decoders = {
        "pico (LA3)": ["model=pico"],
        "dinomaly (linear)": ["model=dinomaly"],
        "softmax decoder": ["model=dinomaly", "stage/decoder@model.decoder=softmax_attention"],
    }
    for size in (224, 322, 448):  # 322 = 23 x 14 (the 320 rounded to the patch)
        # the pipelines resize their input to model.input_size (224 in the configs): set it to the size
        fns = {}
        for label, overrides in decoders.items():
            model = _model(cfg, [*overrides, f"model.input_size={size}"])
            fns[label] = lambda t, m=model: m.predict({"image": t, "mask": torch.zeros(2, 1, 256, 256)})
        x = torch.rand(2, 3, size, size, generator=generator)
        for label, speed in best_throughputs(fns, x, 1, rounds, precision).items():
            rows.append(
                {
                    "suite": "inference",
                    "name": f"{label} at {size} px ({(size // 14) ** 2} tokens)",
                    "value": round(1000 / speed, 1),
                    "unit": "ms/img",
                }
            )
    return rows
