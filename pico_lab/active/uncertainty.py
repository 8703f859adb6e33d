"""A scale-free view uncertainty for active canonicalization, beside the paper's Eq. 7.

The paper's U (Eq. 7) is the squared reconstruction error ||E(x) - D(z)||^2, in feature space here (the
decoders reconstruct encoder features; ``uncertainty`` of every model's ``predict``). The training loss is a
cosine, which ignores scale, so that error mostly measures the decoder's output size (||d||^2 / C ~ 0.37 where
||e||^2 / C is 0.003-0.03), not whether the view is explained.

``map_uncertainty`` instead reduces the detector's own anomaly map — the per-patch distance it scores with
(1 - cos(e, d) for the reconstruction models, the nearest-neighbour distance for PatchCore) — over the
object's pixels only (``foreground``: the simulator's segmentation, or a background-difference mask on replay),
by ``mean`` or the mean of the ``top_fraction`` largest values (``top``). For the reconstruction models it is
invariant to scaling the decoder's output (``tests/test_active_uncertainty.py``).
"""

from __future__ import annotations

import torch
from torch import Tensor

REDUCTIONS = ("mean", "top")


def map_uncertainty(
    anomaly_map: Tensor, foreground: Tensor | None = None, reduction: str = "mean", top_fraction: float = 0.1
) -> Tensor:
    """(B,) uncertainty from (B, 1, H, W) or (B, H, W) maps over each image's ``foreground`` pixels.

    An image whose foreground is empty (the object out of view) falls back to all of its pixels.
    """
    if reduction not in REDUCTIONS:
        raise ValueError(f"map_uncertainty: reduction={reduction!r}; expected one of {REDUCTIONS}")
    if not 0.0 < top_fraction <= 1.0:
        raise ValueError(f"map_uncertainty: top_fraction must be in (0, 1], got {top_fraction}")
    maps = anomaly_map.float().reshape(anomaly_map.shape[0], -1)
    if foreground is None:
        mask = torch.ones_like(maps, dtype=torch.bool)
    else:
        mask = foreground.reshape(foreground.shape[0], -1).bool()
        if mask.shape != maps.shape:
            raise ValueError(f"map_uncertainty: foreground {tuple(foreground.shape)} does not match the map's pixels "
                             f"{tuple(anomaly_map.shape)}")
        mask = torch.where(mask.any(dim=1, keepdim=True), mask, torch.ones_like(mask))
    values = []
    for row, keep in zip(maps, mask):
        pixels = row[keep]
        if reduction == "top":
            k = max(1, int(round(top_fraction * pixels.numel())))
            pixels = pixels.topk(k).values
        values.append(pixels.mean())
    return torch.stack(values)
