"""Suites ``inference`` (pipeline vs encoder images/s, cost vs image size) and ``memory`` (peak RSS).

``inference``: the same batch (8 images), size (224 px) and precision (bf16 encoder; bf16 autocast
for the rest) for the encoder's full forward (all 12 ViT blocks) and for the whole PiCo and
Dinomaly pipelines (Stage I, encoder to block 9, bottleneck, 8 decoder blocks, map at 256 px,
Gaussian, top-1 % score). The ratio pipeline / encoder is the target (anomalib: 0.53 here; ≥ 0.6).
Side by side, same images and autocast: anomalib's own Dinomaly (``DinomalyModel``, eval: map and
score) on the same weights, its encoder alone, their ratio and ours / anomalib's
(:mod:`pico_lab.bench.anomalib_dinomaly`; optional extra ``bench``, else one row says it is missing).
Then inference ms/image at 224, 322 (320 rounded to the patch) and 448 px for linear (LA3,
Dinomaly) and softmax decoders.
"""

from __future__ import annotations

import resource
import subprocess
import sys
import time

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig
from timm.data import IMAGENET_DEFAULT_MEAN, IMAGENET_DEFAULT_STD

from pico_lab.registry import register


def _throughput(fn, images: torch.Tensor, repeats: int) -> float:
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        fn(images)  # warm-up
        start = time.perf_counter()
        for _ in range(repeats):
            fn(images)
    return repeats * images.shape[0] / (time.perf_counter() - start)


def _model(cfg: DictConfig, overrides: list[str]):
    from pico_lab.configs import compose_config

    composed = compose_config(
        [*overrides, f"paths.output_dir={cfg.paths.output_dir}", f"paths.cache_dir={cfg.paths.cache_dir}"]
    )
    return instantiate(composed.model, _convert_="all").eval()


def anomalib_rows(images: torch.Tensor, repeats: int, cache_dir: str | None, dinomaly_speed: float) -> list[dict]:
    """anomalib's Dinomaly and its encoder on ``images`` (as our rows: ``_throughput``, bf16 autocast).

    anomalib normalises in its PreProcessor, outside the torch model; our pipelines normalise inside,
    so the ImageNet normalisation is timed here too. One row instead when anomalib is not installed.
    """
    from pico_lab.bench import anomalib_dinomaly as adapter

    if not adapter.anomalib_available():
        return [{"suite": "inference", "name": f"anomalib not installed ({adapter.INSTALL_HINT})", "value": "-"}]
    from importlib.metadata import version

    model = adapter.build_anomalib_dinomaly(cache_dir)
    mean = torch.tensor(IMAGENET_DEFAULT_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_DEFAULT_STD).view(1, 3, 1, 1)
    full = _throughput(lambda x: model((x - mean) / std).anomaly_map, images, repeats)
    encoder = _throughput(lambda x: model.encoder((x - mean) / std), images, repeats)
    label = f"anomalib {version('anomalib')} Dinomaly"
    size = images.shape[-1]
    return [
        {
            "suite": "inference",
            "name": f"{label} full forward (eval: map + score), {size} px",
            "value": round(full, 1),
            "unit": "img/s",
        },
        {
            "suite": "inference",
            "name": f"{label} encoder forward (all 12 blocks run; tokens of 2..9), {size} px",
            "value": round(encoder, 1),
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
            "value": round(dinomaly_speed / full, 3),
            "unit": "speed ratio (> 1: ours faster)",
        },
    ]


@register("bench", "inference")
def inference_throughput(cfg: DictConfig) -> list[dict]:
    repeats, batch = int(cfg.bench.get("repeats", 5)), 8
    generator = torch.Generator().manual_seed(0)
    images = torch.rand(batch, 3, 224, 224, generator=generator)
    from pico_lab.backbones.imgfocus import Dinov2ViTS14ImgFocus

    encoder = Dinov2ViTS14ImgFocus(layers=list(range(12)), precision="bf16", cache_dir=cfg.paths.cache_dir)
    full = _throughput(encoder, images, repeats)
    rows = [
        {
            "suite": "inference",
            "name": "encoder full forward (12 blocks), 224 px",
            "value": round(full, 1),
            "unit": "img/s",
        }
    ]
    mask = torch.zeros(batch, 1, 256, 256)
    speeds: dict[str, float] = {}
    for name in ("pico", "dinomaly"):
        model = _model(cfg, [f"model={name}"])
        speed = speeds[name] = _throughput(lambda x, m=model: m.predict({"image": x, "mask": mask}), images, repeats)
        rows += [
            {"suite": "inference", "name": f"{name} pipeline, 224 px", "value": round(speed, 1), "unit": "img/s"},
            {
                "suite": "inference",
                "name": f"{name} / encoder",
                "value": round(speed / full, 3),
                "unit": "ratio (target ≥ 0.6; anomalib 0.53)",
            },
        ]
    rows += anomalib_rows(images, repeats, cfg.paths.cache_dir, speeds["dinomaly"])
    for label, overrides in (
        ("pico (LA3)", ["model=pico"]),
        ("dinomaly (linear)", ["model=dinomaly"]),
        ("softmax decoder", ["model=dinomaly", "stage/decoder@model.decoder=softmax_attention"]),
    ):
        for size in (224, 322, 448):  # 322 = 23 x 14 (the 320 rounded to the patch)
            # the pipelines resize their input to model.input_size (224 in the configs): set it to the size
            model = _model(cfg, [*overrides, f"model.input_size={size}"])
            x = torch.rand(2, 3, size, size, generator=generator)
            speed = _throughput(
                lambda t, m=model: m.predict({"image": t, "mask": torch.zeros(2, 1, 256, 256)}), x, max(1, repeats // 2)
            )
            rows.append(
                {
                    "suite": "inference",
                    "name": f"{label} at {size} px ({(size // 14) ** 2} tokens)",
                    "value": round(1000 / speed, 1),
                    "unit": "ms/img",
                }
            )
    return rows


@register("bench", "memory")
def training_memory(cfg: DictConfig) -> list[dict]:
    """Peak RSS of a short training + test run of the default config (a child process)."""
    steps = int(cfg.bench.get("memory_steps", 60))
    command = [
        sys.executable,
        "-m",
        "pico_lab",
        f"trainer.max_steps={steps}",
        "trainer.limit_test_batches=10",
        "logger=none",
        f"paths.root_dir={cfg.paths.output_dir}/memory_run",
        f"paths.cache_dir={cfg.paths.cache_dir}",
        f"paths.data_dir={cfg.paths.data_dir}",
    ]
    start = time.perf_counter()
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"memory run failed: {result.stderr[-2000:]}")
    peak_gib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20  # KiB on Linux
    return [
        {
            "suite": "memory",
            "name": f"peak RSS, default config, {steps} training steps + test",
            "value": round(peak_gib, 2),
            "unit": "GiB (target ≤ 2.5)",
            "seconds": round(time.perf_counter() - start),
        }
    ]
