"""Exact nearest-neighbour search against a memory bank, in chunks (bounded memory, fp32 distances)."""

from __future__ import annotations

import torch
from torch import Tensor


def nearest_neighbors(queries: Tensor, bank: Tensor, k: int = 1, chunk_size: int = 4096) -> tuple[Tensor, Tensor]:
    """Euclidean distances (Q, k) and bank indices (Q, k) of the ``k`` nearest bank rows of each query.

    Queries are processed ``chunk_size`` rows at a time, so memory is bounded by chunk_size x len(bank)
    distances; distances are computed in float32 outside any autocast, as
    sqrt(max(|q|² - 2 q·b + |b|², 0)), sorted ascending.
    """
    if queries.ndim != 2 or bank.ndim != 2 or queries.shape[1] != bank.shape[1]:
        raise ValueError(
            f"nearest_neighbors: queries (Q, D) and bank (M, D) must share D; got {tuple(queries.shape)} "
            f"and {tuple(bank.shape)}"
        )
    if not 1 <= k <= bank.shape[0]:
        raise ValueError(f"nearest_neighbors: k={k} must be in [1, {bank.shape[0]}] (the bank size)")
    if chunk_size < 1:
        raise ValueError(f"nearest_neighbors: chunk_size must be >= 1, got {chunk_size}")
    distances, indices = [], []
    with torch.autocast(device_type=queries.device.type, enabled=False):
        bank = bank.float()
        bank_sq = (bank * bank).sum(dim=1)
        # one chunk when traced for ONNX export: a traced split would fix the exported batch size
        chunks = (queries,) if torch.jit.is_tracing() else queries.split(chunk_size)
        for chunk in chunks:
            chunk = chunk.float()
            squared = torch.addmm(bank_sq, chunk, bank.T, alpha=-2.0) + (chunk * chunk).sum(dim=1, keepdim=True)
            values, index = squared.topk(k, dim=1, largest=False)
            distances.append(values.clamp_min_(0).sqrt_())
            indices.append(index)
    if not distances:
        return bank.new_zeros(0, k), torch.zeros(0, k, dtype=torch.long, device=bank.device)
    return torch.cat(distances), torch.cat(indices)
