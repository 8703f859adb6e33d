"""Suite ``patchcore``: fit and inference time of our PatchCore and anomalib 2.7's, in the same run.

One class of ``bench.patchcore.train_images`` training and ``test_images`` test images (random, 224 px:
the cost depends only on the patch and bank counts), the side-by-side configuration of
``outputs/reference/patchcore_vs_anomalib/``: EfficientNet-Lite0 stride 8 + 16 in fp32 for both, coreset
ratio 0.1, 9 re-weighting neighbours. Each model is fitted and run in turn (interleaved rounds: at least
3 (a median), until every model's last fits agree within ``bench.spread``, at most ``bench.rounds``); the
median is reported; glibc's mmap threshold is pinned first (:func:`pico_lab.memory.pin_mmap_threshold`:
without it anomalib's coreset loop, an N x d temporary per centre between small tensors, grew the heap past
24 GiB in some runs).
anomalib's rows need the ``bench`` extra.
"""

from __future__ import annotations

import statistics
import time

import torch
from omegaconf import DictConfig

from baselines.anomalib.dinomaly import INSTALL_HINT, anomalib_available
from pico_lab.bench import rate
from pico_lab.bench.timing import Repeats, timing_columns
from pico_lab.memory import pin_mmap_threshold
from pico_lab.registry import register

#: Our model in the side-by-side configuration (conf/model/patchcore.yaml with these overrides).
OURS = [
    "model=patchcore",
    "backbone@model.backbone=efficientnet_lite0",
    "model.backbone.layers=[2,3]",
    "model.backbone.precision=fp32",
    "model.feature_groups=[[0],[1]]",
    "model.embed_dim=null",
]


def _images(count: int, seed: int) -> list[dict]:
    generator = torch.Generator().manual_seed(seed)
    return [
        {
            "image": torch.rand(min(16, count - s), 3, 224, 224, generator=generator),
            "category": ["bench"] * min(16, count - s),
            "mask": torch.zeros(min(16, count - s), 1, 256, 256),
        }
        for s in range(0, count, 16)
    ]


def _time(model, train: list[dict], test: list[dict]) -> tuple[float, float]:
    start = time.perf_counter()
    model.fit(train)
    fitted = time.perf_counter()
    with torch.no_grad():
        for batch in test:
            model.predict(batch)
    return fitted - start, sum(len(b["image"]) for b in test) / (time.perf_counter() - fitted)


@register("bench", "patchcore")
def patchcore_side_by_side(cfg: DictConfig) -> list[dict]:
    from pico_lab.bench.inference_suite import _model

    pinned = pin_mmap_threshold()
    settings = cfg.bench.patchcore
    train, test = _images(int(settings.train_images), 0), _images(int(settings.test_images), 1)
    factories = {"ours": lambda: _model(cfg, [*OURS, "seed=0"])}
    if anomalib_available():
        from baselines.anomalib.patchcore import AnomalibPatchCore

        factories["anomalib 2.7"] = lambda: AnomalibPatchCore(categories=["bench"], seed=0)
    timings: dict[str, list[tuple[float, float]]] = {name: [] for name in factories}
    base = Repeats.from_cfg(cfg)
    most = max(1, int(cfg.bench.rounds))
    rule = Repeats(min(max(3, base.min_repeats), most), most, base.spread)  # a median: 3 rounds unless capped
    while not all(rule.settled([fit for fit, _ in values]) for values in timings.values()):
        for name, make in factories.items():
            timings[name].append(_time(make(), train, test))
    images = sum(len(b["image"]) for b in train)
    rows = []
    for name, values in timings.items():
        fit = statistics.median(v[0] for v in values)
        images_per_s = statistics.median(v[1] for v in values)
        common = {
            "suite": "patchcore",
            "images": images,
            "mmap_threshold_pinned": pinned,
            **timing_columns([fit for fit, _ in values], rule),
        }
        rows.append({**common, "name": f"{name}: fit (features + coreset)", "value": round(fit, 2), "unit": "s"})
        rows.append({**common, "name": f"{name}: inference", "value": rate(images_per_s), "unit": "img/s"})
    if "anomalib 2.7" in timings:
        ours, theirs = timings["ours"], timings["anomalib 2.7"]
        fit_ratio = statistics.median(v[0] for v in theirs) / statistics.median(v[0] for v in ours)
        infer_ratio = statistics.median(v[1] for v in ours) / statistics.median(v[1] for v in theirs)
        rows.append(
            {
                "suite": "patchcore",
                "name": "fit: anomalib time / ours",
                "value": round(fit_ratio, 2),
                "unit": "ratio (target ≥ 1)",
            }
        )
        rows.append(
            {
                "suite": "patchcore",
                "name": "inference: ours / anomalib img/s",
                "value": round(infer_ratio, 2),
                "unit": "ratio (target ≥ 1)",
            }
        )
    else:
        rows.append({"suite": "patchcore", "name": "anomalib rows skipped", "value": INSTALL_HINT, "unit": ""})
    return rows
