"""Greedy k-centre coreset selection on a sparse random projection (PatchCore §3.2, Algorithm 1).

The coreset is chosen greedily (Sener & Savarese, 2018): start from one random patch, then repeatedly
add the patch farthest from the chosen set (minimax facility location). Distances for the selection
are computed on a sparse random projection of the features to ``projection_dim`` dimensions
(Johnson-Lindenstrauss; the paper uses 128); the bank keeps the full features of the chosen patches.

Cost: one matrix-vector product over the N candidates per chosen patch, about N·M·d multiply-adds for
a coreset of M patches in d projected dimensions (memory-bound on a CPU: N·d values read per step).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor


def sparse_random_projection(in_dim: int, out_dim: int, generator: torch.Generator | None = None) -> Tensor:
    """(in_dim, out_dim) "very sparse" random projection (Li, Hastie & Church, 2006; scikit-learn's default).

    Entries are ±sqrt(1 / (density · out_dim)) with probability density / 2 each and 0 otherwise, with
    density = 1 / sqrt(in_dim), so squared distances are preserved in expectation.
    """
    if in_dim < 1 or out_dim < 1:
        raise ValueError(f"sparse_random_projection: dimensions must be positive, got {in_dim} -> {out_dim}")
    density = 1.0 / math.sqrt(in_dim)
    draw = torch.rand(in_dim, out_dim, generator=generator)
    signs = torch.where(draw < density / 2, -1.0, torch.where(draw < density, 1.0, 0.0))
    return signs * math.sqrt(1.0 / (density * out_dim))


def greedy_coreset(
    features: Tensor, count: int, projection_dim: int | None = 128, generator: torch.Generator | None = None
) -> Tensor:
    """Indices (count,) of the greedy k-centre coreset of ``features`` (N, D), in selection order.

    ``projection_dim``: select on a sparse random projection to this many dimensions (None or >= D:
    on the features themselves). The first centre is drawn from ``generator``; ties go to the lowest index.
    """
    if features.ndim != 2:
        raise ValueError(f"greedy_coreset expects (N, D) features, got shape {tuple(features.shape)}")
    n = features.shape[0]
    if count < 1:
        raise ValueError(f"greedy_coreset: count must be >= 1, got {count}")
    if count >= n:
        return torch.arange(n)
    with torch.autocast(device_type=features.device.type, enabled=False):
        x = features.float()
        if projection_dim and projection_dim < x.shape[1]:
            x = x @ sparse_random_projection(x.shape[1], projection_dim, generator).to(x.device)
        x = x.contiguous()
        norms = (x * x).sum(dim=1)
        nearest = torch.full((n,), float("inf"), device=x.device)
        selected = torch.empty(count, dtype=torch.long)
        index = int(torch.randint(n, (1,), generator=generator).item())
        for step in range(count):
            selected[step] = index
            # squared distance of every candidate to the new centre: |x|² - 2 x·c + |c|²
            distance = torch.addmv(norms, x, x[index], alpha=-2.0) + norms[index]
            torch.minimum(nearest, distance, out=nearest)
            index = int(nearest.argmax())
    return selected
