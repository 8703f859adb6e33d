"""PatchCore (Roth et al., "Towards Total Recall in Industrial Anomaly Detection", CVPR 2022) as a ``model`` plugin.

Patch features (§3.1): mid-level features of a frozen backbone, each level averaged over 3×3
neighbourhoods (stride 1), the deeper level upsampled (bilinear) to the finer grid, concatenated and,
as the official code does, average-pooled over channels to a fixed width (``embed_dim``). On a ViT a
level is the mean of a group of blocks (``feature_groups``); all levels share the token grid.

Memory bank (§3.2): every training patch, reduced by greedy k-centre coreset selection on a sparse
random projection (:mod:`baselines.patchcore.coreset`); one bank per class by default (``unified=False``),
built from that class's training images only. Fitting is one pass over the training split, no optimiser.

Scoring (§3.3): each test patch's distance to its nearest bank patch gives the map (upsampled to the mask
size, Gaussian-smoothed with the pipeline's σ = 4 rule); the image score is the largest patch distance s*
re-weighted by how isolated its nearest bank patch m* is (Eq. 7):
s = (1 − exp‖m_test − m*‖ / Σ_{m ∈ N_b(m*)} exp‖m_test − m‖) · s*, N_b the ``num_neighbors`` bank
neighbours of m* (m* included). Uncertainty: the mean nearest-neighbour distance over the image.
"""

from __future__ import annotations

import logging
import math
import time
import zlib
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from baselines.patchcore.coreset import greedy_coreset
from baselines.patchcore.search import nearest_neighbors
from baselines.rdpp.model import resize_input
from pico_lab.models.base import AnomalyModel, WeightedLoss
from pico_lab.models.pipeline import gaussian_smooth
from pico_lab.registry import register

log = logging.getLogger(__name__)
UNIFIED = "all"  # the bank name when one bank serves every class


def reweighted_scores(
    patches: Tensor, scores: Tensor, nn_index: Tensor, bank: Tensor, num_neighbors: int
) -> Tensor:
    """PatchCore Eq. 7 for each image: (n,) re-weighted maximum patch distance.

    ``patches`` (n, P, D) test patches, ``scores`` (n, P) their nearest-neighbour distances, ``nn_index``
    (n, P) the index of that neighbour in ``bank`` (M, D). ``num_neighbors`` <= 1 returns the plain maximum.
    """
    rows = torch.arange(scores.shape[0], device=scores.device)
    best = scores.argmax(dim=1)
    top = scores[rows, best]
    k = min(int(num_neighbors), bank.shape[0])
    if k <= 1:
        return top
    with torch.autocast(device_type=bank.device.type, enabled=False):
        m_star = bank[nn_index[rows, best]].float()
        _, support = nearest_neighbors(m_star, bank, k=k)  # N_b(m*), m* itself included
        test_patch = patches[rows, best].float()
        distances = (bank[support].float() - test_patch.unsqueeze(1)).norm(dim=-1)  # (n, k)
        weight = 1.0 - torch.exp(top - torch.logsumexp(distances, dim=1))
    return weight * top


def adaptive_pool_matrix(in_dim: int, out_dim: int) -> Tensor:
    """(in_dim, out_dim) matrix m with x @ m == adaptive_avg_pool1d(x, out_dim) (torch's bin edges)."""
    if not 1 <= out_dim <= in_dim:
        raise ValueError(f"patchcore embed_dim={out_dim} must be in [1, {in_dim}] (the concatenated feature width)")
    matrix = torch.zeros(in_dim, out_dim)
    for j in range(out_dim):
        start, end = (j * in_dim) // out_dim, -((-(j + 1) * in_dim) // out_dim)
        matrix[start:end, j] = 1.0 / (end - start)
    return matrix


@register("model", "patchcore")
class PatchCore(AnomalyModel):
    """Memory-bank detector on frozen patch features; ``fit(batches)`` builds the banks, nothing trains.

    ``feature_groups`` index the backbone's returned layers: each group is one level (mean of its
    layers); coarser levels are upsampled to the finest level's grid and all are concatenated in the
    listed order. ``max_candidates``: optional random pre-subsample of each class's patches before the
    coreset (None: all). ``seed`` fixes projection, first centre and
    pre-subsample per class. ``chunk_size``: query patches per nearest-neighbour chunk.
    """

    training_free = True

    def __init__(
        self,
        backbone: nn.Module,
        feature_groups: Sequence[Sequence[int]] = ((0, 1), (2, 3)),
        pool_size: int = 3,
        embed_dim: int | None = 384,
        coreset_ratio: float = 0.1,
        max_candidates: int | None = None,
        projection_dim: int | None = 128,
        num_neighbors: int = 9,
        unified: bool = False,
        blur_sigma: float = 4.0,
        chunk_size: int = 4096,
        input_size: int | None = 224,
        seed: int = 0,
        losses: Mapping[str, WeightedLoss] | None = None,
    ) -> None:
        super().__init__(losses)
        widths = list(backbone.out_channels)
        groups = [[int(i) for i in g] for g in feature_groups]
        bad = [i for g in groups for i in g if not 0 <= i < len(widths)]
        if not groups or any(not g for g in groups) or bad:
            raise ValueError(
                f"patchcore feature_groups {groups} must be non-empty groups of indices into the backbone's "
                f"{len(widths)} layers {getattr(backbone, 'layers', '')}"
            )
        uneven = [g for g in groups if len({widths[i] for i in g}) != 1]
        if uneven:
            raise ValueError(f"patchcore feature_groups {uneven} average layers of different widths {widths}")
        if not 0.0 < coreset_ratio <= 1.0:
            raise ValueError(f"patchcore coreset_ratio={coreset_ratio} must be in (0, 1]")
        if pool_size < 1 or pool_size % 2 == 0:
            raise ValueError(f"patchcore pool_size={pool_size} must be an odd number >= 1")
        self.backbone = backbone
        self.feature_groups = groups
        self.pool = nn.AvgPool2d(pool_size, stride=1, padding=pool_size // 2) if pool_size > 1 else nn.Identity()
        concatenated = sum(widths[g[0]] for g in groups)
        self.feature_dim = int(embed_dim) if embed_dim else concatenated
        # Channel average pooling to feature_dim as a fixed matrix (= adaptive_avg_pool1d; exports to ONNX).
        self.register_buffer("channel_pool", adaptive_pool_matrix(concatenated, self.feature_dim), persistent=False)
        self.embed_dim = embed_dim
        self.coreset_ratio = float(coreset_ratio)
        self.max_candidates = max_candidates
        self.projection_dim = projection_dim
        self.num_neighbors = int(num_neighbors)
        self.unified = bool(unified)
        self.blur_sigma = float(blur_sigma)
        self.chunk_size = int(chunk_size)
        self.input_size = input_size
        self.seed = int(seed)
        # The banks of every class, concatenated; bank c is memory_bank[offsets[c]:offsets[c + 1]].
        self.register_buffer("memory_bank", torch.zeros(0, self.feature_dim))
        self.register_buffer("bank_offsets", torch.zeros(1, dtype=torch.long))
        # The banks' class names as UTF-8 bytes joined by newlines: a tensor, so checkpoints load with
        # weights_only=True and the ONNX tracer sees only tensors.
        self.register_buffer("bank_names", torch.zeros(0, dtype=torch.uint8))

    @property
    def bank_classes(self) -> list[str]:
        return bytes(self.bank_names.tolist()).decode().split("\n") if self.bank_names.numel() else []

    # -- checkpoints: the banks' sizes are known only after fitting -------------------------------------
    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        for name in ("memory_bank", "bank_offsets", "bank_names"):
            value = state_dict.get(prefix + name)
            if value is not None:  # resize the empty buffer to the saved bank, then load strictly
                setattr(self, name, torch.empty_like(value, device=getattr(self, name).device))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @property
    def fitted(self) -> bool:
        return bool(self.bank_classes)

    def bank(self, name: str) -> Tensor:
        classes = self.bank_classes
        if not classes:
            raise RuntimeError("patchcore has no memory bank yet: fit it (task=train) or load a checkpoint")
        key = UNIFIED if self.unified else name
        if key not in classes:
            raise KeyError(f"patchcore has no memory bank for class {name!r}; its banks: {classes}")
        i = classes.index(key)
        return self.memory_bank[self.bank_offsets[i] : self.bank_offsets[i + 1]]

    # -- features ---------------------------------------------------------------------------------------
    def embed(self, image: Tensor) -> Tensor:
        """Locally aware patch features (B, D, h, w) in float32."""
        image = resize_input(image, self.input_size)
        # the backbone runs in its own precision; everything after it in float32, outside any autocast
        with torch.no_grad(), torch.autocast(device_type=image.device.type, enabled=False):
            features = self.backbone(image)
            if self.backbone.kind == "vit":
                features = self.backbone.tokens_to_maps(features, self.backbone.grid(*image.shape[-2:]))
            levels = [self.pool(torch.stack([features[i] for i in g]).mean(dim=0).float()) for g in self.feature_groups]
            size = max((lv.shape[-2:] for lv in levels), key=lambda hw: hw[0] * hw[1])  # the finest grid
            levels = [
                lv if lv.shape[-2:] == size else F.interpolate(lv, size=size, mode="bilinear", align_corners=False)
                for lv in levels
            ]
            embedding = torch.cat(levels, dim=1)
            if self.channel_pool.shape[0] != self.channel_pool.shape[1]:  # to the fixed width
                embedding = torch.einsum("bchw,cd->bdhw", embedding, self.channel_pool)
        return embedding.contiguous()

    def _patches(self, image: Tensor) -> tuple[Tensor, tuple[int, int]]:
        embedding = self.embed(image)
        b, d, h, w = embedding.shape
        return embedding.permute(0, 2, 3, 1).reshape(b, h * w, d), (h, w)

    # -- fitting ----------------------------------------------------------------------------------------
    def fit(self, batches: Iterable[dict]) -> None:
        """One pass over the training batches: collect every patch per class, then one coreset per class."""
        start = time.perf_counter()
        collected: dict[str, list[Tensor]] = defaultdict(list)
        images = 0
        for batch in batches:
            patches, _ = self._patches(batch["image"])
            names = [UNIFIED] * len(patches) if self.unified else list(batch["category"])
            for name, image_patches in zip(names, patches):
                collected[name].append(image_patches)
            images += len(patches)
        if not collected:
            raise ValueError("patchcore.fit got no training images")
        log.info("patchcore: features of %d training images in %.1f s", images, time.perf_counter() - start)
        banks, names = [], sorted(collected)
        for name in names:
            begin = time.perf_counter()
            candidates = torch.cat(collected.pop(name))
            generator = torch.Generator().manual_seed(self.seed * 1_000_003 + zlib.crc32(name.encode()))
            total = len(candidates)
            if self.max_candidates and total > self.max_candidates:
                candidates = candidates[torch.randperm(total, generator=generator)[: self.max_candidates]]
            count = max(1, math.ceil(self.coreset_ratio * len(candidates)))
            chosen = greedy_coreset(candidates, count, self.projection_dim, generator)
            banks.append(candidates[chosen].clone())
            log.info(
                "patchcore: class %s bank %d of %d patches (%d candidates) in %.1f s",
                name, count, total, len(candidates), time.perf_counter() - begin,
            )
        sizes = torch.tensor([0] + [len(b) for b in banks])
        self.memory_bank = torch.cat(banks).to(self.memory_bank.device)
        self.bank_offsets = sizes.cumsum(0).to(self.bank_offsets.device)
        encoded = list("\n".join(names).encode())
        self.bank_names = torch.tensor(encoded, dtype=torch.uint8, device=self.bank_names.device)

    # -- scoring ----------------------------------------------------------------------------------------
    def forward(self, batch: dict) -> dict[str, Tensor]:
        return self.predict(batch)

    def predict(self, batch: dict) -> dict[str, Tensor]:
        patches, (h, w) = self._patches(batch["image"])
        n = len(patches)
        names = list(batch.get("category") or [])
        if self.unified or (not names and len(self.bank_classes) == 1):
            names = [self.bank_classes[0] if self.bank_classes else UNIFIED] * n
        if len(names) != n:
            raise KeyError(
                f"patchcore has one memory bank per class ({self.bank_classes}) and needs each image's class: the "
                "batch field 'category' (task=predict / export: category=NAME), or banks fitted with model.unified=true"
            )
        scores = patches.new_zeros(n, h * w, dtype=torch.float32)
        image_scores = patches.new_zeros(n, dtype=torch.float32)
        for name in dict.fromkeys(names):
            rows = torch.tensor([i for i, c in enumerate(names) if c == name], device=patches.device)
            bank = self.bank(name)
            query = patches[rows]
            distance, index = nearest_neighbors(query.reshape(-1, query.shape[-1]), bank, 1, self.chunk_size)
            distance, index = distance.view(len(rows), -1), index.view(len(rows), -1)
            scores[rows] = distance
            image_scores[rows] = reweighted_scores(query, distance, index, bank, self.num_neighbors)
        size = batch["mask"].shape[-2:] if "mask" in batch else batch["image"].shape[-2:]
        maps = F.interpolate(scores.view(n, 1, h, w), size=size, mode="bilinear", align_corners=False)
        return {
            "anomaly_map": gaussian_smooth(maps, self.blur_sigma),
            "pred_score": image_scores,
            "uncertainty": scores.mean(dim=1),
        }
