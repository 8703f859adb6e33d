"""Suite ``backbones``: frozen-encoder throughput (images/s) at 224 px, batch 8, fp32 and bf16.

Rows for the two wheel backbones with their real weights (default layers, so the ViT stops after
block 9 of 12; plus the full 12-block ViT-S for comparison with plain ViT-S/14 numbers) and, for
the ``timm_file`` architectures the baselines publish with (DINOv2 ViT-B/14-reg4 for Dinomaly,
WideResNet50-2 for RD++/MSFlow), the same wrapper around a randomly initialised timm model —
their weight files are not on this machine and speed does not depend on weight values.
Options (``+bench.KEY=...``): ``backbone_batch`` (8), ``backbone_image_size`` (224),
``backbone_names`` (all rows' names); timed batches after one warm-up batch until the fastest ``bench.min_repeats``
agree within ``bench.spread``, at most ``bench.repeats`` (:mod:`pico_lab.bench.timing`).
``value`` is batch / median batch time, ``best`` batch / fastest batch time; ``load_avg_1m`` is the
machine's load when the row started (other processes share the CPU cores: compare rows with low load).
On a CPU without native bf16 (:func:`pico_lab.hardware.cpu_has_native_bf16`) a bf16 row times one batch of
:data:`EMULATED_BATCH` images after a one-image warm-up (``bf16: emulated``, its ``batch`` column says so): emulated
kernels run 5-20x slower than fp32 there (a batch of 8 of the ViT-B took 38 s on the 2-core AVX2 host), so a full
batch, or repeating it, would be most of the suite's time for a figure that only shows bf16 is not the path to take
on that CPU.
"""

from __future__ import annotations

import os
import statistics
from collections.abc import Callable

import timm
import torch
from omegaconf import DictConfig, OmegaConf
from timm.models.vision_transformer import VisionTransformer

from pico_lab.backbones.base import PRECISIONS, FrozenBackbone
from pico_lab.backbones.cnn import CNNPyramid
from pico_lab.backbones.vit import DINOMALY_LAYERS, ViTTokens
from pico_lab.bench import rate
from pico_lab.bench.timing import Repeats, time_until_settled, timing_columns
from pico_lab.hardware import cpu_has_native_bf16
from pico_lab.registry import register

#: Images of the one timed batch of an emulated bf16 row.
EMULATED_BATCH = 2


def _random_timm(arch: str, layers: list[int]) -> Callable[[str], FrozenBackbone]:
    def build(precision: str) -> FrozenBackbone:
        model = timm.create_model(arch, pretrained=False).eval()
        cfg = model.pretrained_cfg
        vit = isinstance(model, VisionTransformer)
        encoder = ViTTokens(model, layers) if vit else CNNPyramid(model, layers)
        return FrozenBackbone(encoder, f"timm_file:{arch}", cfg["mean"], cfg["std"], precision)

    return build


def _specs(cache_dir: str | None) -> dict[str, tuple[str, Callable[[str], FrozenBackbone]]]:
    from pico_lab.backbones.efficientnet_lite import EfficientNetLite0
    from pico_lab.backbones.imgfocus import Dinov2ViTS14ImgFocus

    layers = list(DINOMALY_LAYERS)
    return {
        "dinov2_vits14_imgfocus": (
            "wheel",
            lambda p: Dinov2ViTS14ImgFocus(layers=layers, precision=p, cache_dir=cache_dir),
        ),
        "dinov2_vits14_imgfocus_12blocks": (
            "wheel",
            lambda p: Dinov2ViTS14ImgFocus(layers=[11], precision=p, cache_dir=cache_dir),
        ),
        "efficientnet_lite0": ("wheel", lambda p: EfficientNetLite0(layers=[1, 2, 3], precision=p)),
        "timm_file:vit_base_patch14_reg4_dinov2": (
            "random init (speed only)",
            _random_timm("vit_base_patch14_reg4_dinov2", layers),
        ),
        "timm_file:wide_resnet50_2": ("random init (speed only)", _random_timm("wide_resnet50_2", [1, 2, 3])),
    }


def batch_seconds(
    backbone: FrozenBackbone, images: torch.Tensor, rule: Repeats, warm_up: torch.Tensor | None = None
) -> list[float]:
    """Wall-clock seconds of each timed batch of ``backbone(images)`` (until ``rule`` settles), after one warm-up
    call on ``warm_up`` (default the batch itself)."""
    with torch.inference_mode():
        backbone(images if warm_up is None else warm_up)
        return time_until_settled(lambda: backbone(images), rule)


@register("bench", "backbones")
def backbone_throughput(cfg: DictConfig) -> list[dict]:
    rule = Repeats.from_cfg(cfg)
    batch = int(OmegaConf.select(cfg, "bench.backbone_batch", default=8))
    size = int(OmegaConf.select(cfg, "bench.backbone_image_size", default=224))
    cache_dir = OmegaConf.select(cfg, "paths.cache_dir", default=None)
    specs = _specs(cache_dir)
    wanted = list(OmegaConf.select(cfg, "bench.backbone_names", default=None) or specs)
    unknown = [n for n in wanted if n not in specs]
    if unknown:
        raise ValueError(f"bench.backbone_names: unknown {unknown}; known: {list(specs)}")
    images = torch.rand(batch, 3, size, size, generator=torch.Generator().manual_seed(0))
    native_bf16 = cpu_has_native_bf16()
    rows = []
    for name in wanted:
        weights, build = specs[name]
        for precision in PRECISIONS:
            emulated = precision == "bf16" and not native_bf16
            backbone = build(precision)
            load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
            timed = images[:EMULATED_BATCH] if emulated else images
            if emulated:
                times = batch_seconds(backbone, timed, Repeats(1, 1), warm_up=images[:1])
            else:
                times = batch_seconds(backbone, timed, rule)
            rows.append(
                {
                    "suite": "backbones",
                    "name": f"{name} {precision}",
                    "value": rate(len(timed) / statistics.median(times)),
                    "unit": "img/s",
                    "best": rate(len(timed) / min(times)),
                    "batch": len(timed),
                    "image_size": size,
                    "layers": str(backbone.layers),
                    "weights": weights,
                    "threads": torch.get_num_threads(),
                    "load_avg_1m": round(load, 2),
                    **({"bf16": "emulated"} if emulated else timing_columns(times, rule)),
                }
            )
            del backbone
    return rows
