"""Suite ``baselines``: training samples/s and inference images/s of every compared method.

Each model (``bench.baseline_models``, default PiCo, Dinomaly, RD++, MSFlow, INP-Former) is built from
its YAML config with its real weights and run on ``bench.baseline_batches`` (4) random batches of 8:

- training: one AdamW step per batch at the run's precision (:func:`pico_lab.bench.run_precision`: bf16
  autocast as ``trainer.precision=bf16-mixed`` where it is bf16), passes over the same batches; "first
  pass" includes filling the feature cache of the models that have one (PiCo, Dinomaly, INP-Former), "later
  passes" is the steady state of a multi-epoch run:
  the best of further passes;
- inference: ``predict`` (maps at 256 x 256, scores, uncertainty) at the same precision, no grad, the
  best of several passes.

Passes repeat until the fastest ``bench.min_repeats`` agree within ``bench.spread``, at most
``bench.baseline_repeats`` (:mod:`pico_lab.bench.timing`); ``rounds`` and ``spread_%`` say how it went.

"Best of" (the highest throughput, like ``timeit``'s minimum time) because other processes on a
shared machine only ever slow a pass down.

Sizes: 224 px for every model (the ``+experiment=baselines`` setting); the CNN methods also at 256
px (their M2AD setting). Numbers depend on the machine's load; run it alone.
"""

from __future__ import annotations

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig

from pico_lab.bench import autocast, rate, run_precision
from pico_lab.bench.timing import Repeats, time_until_settled, timing_columns
from pico_lab.registry import register

MODELS = ("pico", "dinomaly", "rdpp", "msflow", "inpformer")
CNN_MODELS = ("rdpp", "msflow")


def _batches(n: int, batch_size: int, size: int, tag: str) -> list[dict]:
    generator = torch.Generator().manual_seed(0)
    return [
        {
            "image": torch.rand(batch_size, 3, size, size, generator=generator),
            "mask": torch.zeros(batch_size, 1, 256, 256),
            "path": [f"bench://{tag}/{b}/{i}" for i in range(batch_size)],
            "category": ["bench"] * batch_size,
            "object": [f"o{b}"] * batch_size,
            "view": ["A000", "A030"] * (batch_size // 2),
            "illumination": ["I01"] * batch_size,
        }
        for b in range(n)
    ]


def _train_pass(model, optimizer, batches: list[dict], precision: str) -> None:
    model.set_schedule_steps(len(batches))
    for step, batch in enumerate(batches):
        with autocast(precision):
            loss = sum(model.compute_losses(batch, step).values())
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()


def _inference(model, batches: list[dict], precision: str) -> None:
    with torch.no_grad(), autocast(precision):
        for batch in batches:
            model.predict(batch)


@register("bench", "baselines")
def baselines_throughput(cfg: DictConfig) -> list[dict]:
    from pico_lab.configs import compose_config

    n_batches = int(cfg.bench.baseline_batches)
    base = Repeats.from_cfg(cfg)
    rule = Repeats(base.min_repeats, max(base.min_repeats, int(cfg.bench.baseline_repeats)), base.spread)
    precision = run_precision(cfg)
    rows = []
    for name in cfg.bench.get("baseline_models", list(MODELS)):
        model_cfg = compose_config(
            [
                f"precision={precision}",
                f"model={name}",
                f"paths.output_dir={cfg.paths.output_dir}",
                f"paths.cache_dir={cfg.paths.cache_dir}",
            ]
        ).model
        for size in (224, 256) if name in CNN_MODELS else (224,):
            torch.manual_seed(0)
            model = instantiate(model_cfg, _convert_="all")
            if hasattr(model, "photometric"):
                model.photometric.requires_grad_(False)  # as after Stage I pre-training: frozen
            model.train()
            optimizer = torch.optim.AdamW(model.trainable_parameters(), lr=1e-4)
            _train_pass(model, optimizer, _batches(1, 8, size, f"{name}-warmup"), precision)  # allocations, lazy init
            batches = _batches(n_batches, 8, size, f"{name}-{size}")
            images = sum(len(b["image"]) for b in batches)

            def train(model=model, optimizer=optimizer, batches=batches) -> None:
                _train_pass(model, optimizer, batches, precision)

            first = time_until_settled(train, Repeats(1, 1))
            later = time_until_settled(train, rule)
            model.eval()
            _inference(model, batches[:1], precision)
            inference = time_until_settled(
                lambda model=model, batches=batches: _inference(model, batches, precision), rule
            )
            context = {
                "suite": "baselines",
                "size": size,
                "batch": 8,
                "threads": torch.get_num_threads(),
                "precision": precision,
            }
            rows += [
                {
                    **context,
                    "name": f"{name}: train, first pass",
                    "value": rate(images / first[0]),
                    "unit": "samples/s",
                },
                {
                    **context,
                    "name": f"{name}: train, later passes (best of {len(later)})",
                    "value": rate(images / min(later)),
                    "unit": "samples/s",
                    **timing_columns(later, rule),
                },
                {
                    **context,
                    "name": f"{name}: inference (best of {len(inference)})",
                    "value": rate(images / min(inference)),
                    "unit": "images/s",
                    **timing_columns(inference, rule),
                },
            ]
    return rows
