"""anomalib 2.7's PatchCore on our EfficientNet-Lite0 weights, as a ``model`` plugin for side-by-side runs.

Needs the optional extra ``bench`` (``anomalib==2.7.0``). ``model=anomalib_patchcore`` wraps one
``anomalib.models.image.patchcore.torch_model.PatchcoreModel`` per class (the torch model, not its
Lightning module), built with ``backbone="tf_efficientnet_lite0"``, ``pre_trained=False`` and our
strictly loaded ImageNet weights (:func:`pico_lab.backbones.efficientnet_lite.build_efficientnet_lite0`)
put into its timm ``features_only`` extractor; layers ``blocks.2`` + ``blocks.4`` are the stride-8 and
stride-16 levels our ``efficientnet_lite0`` backbone calls ``layers=[2, 3]``. Everything else is
anomalib's: 3×3 average pooling, bilinear upsampling and concatenation, ``KCenterGreedy`` on its
``SparseRandomProjection(eps=0.9)`` (the Johnson-Lindenstrauss dimension, not 128), Euclidean
nearest neighbours, the re-weighted score, nearest-neighbour upsampling of the patch scores to the
input size and a σ = 4 Gaussian blur.

The data pipeline and the evaluator are ours (same split, same metrics): images are normalised with
the backbone's mean/std (0.5/0.5) as anomalib's pre-processor would, maps are resized bilinearly from
the input size to the mask size (anomalib resizes to the original image size), and ``uncertainty`` is
the mean of the map (anomalib's model has none). Fitting follows ``Patchcore.training_step`` /
``fit``: every training embedding, then ``subsample_embedding(coreset_ratio)``, per class; the global
RNG that anomalib's sampler draws from is seeded per class and restored afterwards.
"""

from __future__ import annotations

import logging
import time
import zlib
from collections.abc import Iterable, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from baselines.rdpp.model import resize_input
from pico_lab.models.base import AnomalyModel
from pico_lab.registry import register

log = logging.getLogger(__name__)
LAYERS = ("blocks.2", "blocks.4")  # stride 8 and 16 of tf_efficientnet_lite0


def build_anomalib_patchcore(num_neighbors: int = 9) -> nn.Module:
    """anomalib's ``PatchcoreModel`` (EfficientNet-Lite0, stride 8 + 16) with our ImageNet weights, strictly."""
    from anomalib.models.image.patchcore.torch_model import PatchcoreModel

    from pico_lab.backbones.efficientnet_lite import build_efficientnet_lite0

    model = PatchcoreModel(
        layers=list(LAYERS), backbone="tf_efficientnet_lite0", pre_trained=False, num_neighbors=num_neighbors
    )
    extractor = model.feature_extractor.feature_extractor
    ours = build_efficientnet_lite0().state_dict()
    wanted = extractor.state_dict()
    absent = [k for k in wanted if k not in ours]
    if absent:
        raise KeyError(f"anomalib's EfficientNet-Lite0 extractor has weights ours lacks: {absent[:5]}")
    extractor.load_state_dict({k: ours[k] for k in wanted}, strict=True)
    return model.eval()


@register("model", "anomalib_patchcore")
class AnomalibPatchCore(AnomalyModel):
    """One anomalib ``PatchcoreModel`` per class of ``categories`` (the data set's classes)."""

    training_free = True

    def __init__(
        self,
        categories: Sequence[str],
        coreset_ratio: float = 0.1,
        num_neighbors: int = 9,
        input_size: int | None = 224,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if not categories:
            raise ValueError("anomalib_patchcore needs the class names: model.categories (e.g. ${data.categories})")
        self.models = nn.ModuleDict({str(c): build_anomalib_patchcore(num_neighbors) for c in categories})
        self.coreset_ratio, self.input_size, self.seed = float(coreset_ratio), input_size, int(seed)
        self.register_buffer("mean", torch.full((1, 3, 1, 1), 0.5), persistent=False)
        self.register_buffer("std", torch.full((1, 3, 1, 1), 0.5), persistent=False)

    @property
    def fitted(self) -> bool:
        return all(m.memory_bank.numel() > 0 for m in self.models.values())

    def _input(self, image: Tensor) -> Tensor:
        return (resize_input(image, self.input_size).float() - self.mean) / self.std

    def _groups(self, batch: dict) -> dict[str, Tensor]:
        names = list(batch["category"])
        unknown = sorted(set(names) - set(self.models))
        if unknown:
            raise KeyError(
                f"anomalib_patchcore has no model for class(es) {unknown}; model.categories={list(self.models)}"
            )
        return {c: torch.tensor([i for i, n in enumerate(names) if n == c]) for c in dict.fromkeys(names)}

    def fit(self, batches: Iterable[dict]) -> None:
        start = time.perf_counter()
        for model in self.models.values():
            model.train()
        with torch.no_grad(), torch.autocast("cpu", enabled=False):
            for batch in batches:
                image = self._input(batch["image"])
                for name, rows in self._groups(batch).items():
                    self.models[name](image[rows])  # training mode: appends to embedding_store
        log.info("anomalib patchcore: training embeddings in %.1f s", time.perf_counter() - start)
        for name, model in self.models.items():
            begin = time.perf_counter()
            with torch.random.fork_rng():
                torch.manual_seed(self.seed * 1_000_003 + zlib.crc32(name.encode()))
                model.subsample_embedding(self.coreset_ratio)
            model.eval()
            log.info(
                "anomalib patchcore: class %s bank %d in %.1f s",
                name,
                len(model.memory_bank),
                time.perf_counter() - begin,
            )

    def forward(self, batch: dict) -> dict[str, Tensor]:
        return self.predict(batch)

    def predict(self, batch: dict) -> dict[str, Tensor]:
        image = self._input(batch["image"])
        size = batch["mask"].shape[-2:] if "mask" in batch else batch["image"].shape[-2:]
        maps = torch.zeros(len(image), 1, *size)
        scores = torch.zeros(len(image))
        with torch.no_grad(), torch.autocast("cpu", enabled=False):
            for name, rows in self._groups(batch).items():
                model = self.models[name].eval()
                out = model(image[rows])
                maps[rows] = F.interpolate(out.anomaly_map.float(), size=size, mode="bilinear", align_corners=False)
                scores[rows] = out.pred_score.float().flatten()
        return {"anomaly_map": maps, "pred_score": scores, "uncertainty": maps.flatten(1).mean(dim=1)}
