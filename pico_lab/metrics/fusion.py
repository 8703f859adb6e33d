"""Grouping of per-image predictions: objects and views (M2AD "Synergy" protocol).

M2AD's official evaluation:

- object level: object score = mean (optionally geometric mean) of all its image scores; the object
  label is its ``object_label``.
- view level: per (object, view), over illuminations: map = mean, score = mean, mask = max; the view
  label is the max of the image labels (= max(mask) > 0 where labels mean "mask non-empty").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pico_lab.metrics.errors import MetricInputError


@dataclass(frozen=True)
class Groups:
    """Group membership of N samples: ``inverse[i]`` is the group of sample i, 0..num-1."""

    keys: np.ndarray
    inverse: np.ndarray
    counts: np.ndarray

    @classmethod
    def of(cls, keys: np.ndarray) -> Groups:
        unique, inverse, counts = np.unique(np.asarray(keys), return_inverse=True, return_counts=True)
        return cls(unique, inverse.reshape(-1), counts)

    @property
    def num(self) -> int:
        return int(self.keys.size)

    def members(self) -> list[np.ndarray]:
        """Sample indices of each group (ascending within a group)."""
        order = np.argsort(self.inverse, kind="stable")
        return np.split(order, np.cumsum(self.counts)[:-1])


def group_mean(values: np.ndarray, groups: Groups, reduction: str = "mean", what: str = "scores") -> np.ndarray:
    """Per-group mean (``reduction='mean'``) or geometric mean (``'geometric'``) of 1-D values."""
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    if reduction == "mean":
        return np.bincount(groups.inverse, weights=values, minlength=groups.num) / groups.counts
    if reduction == "geometric":
        if (values <= 0).any():
            raise MetricInputError(
                f"geometric-mean fusion of {what} needs positive scores; found {int((values <= 0).sum())} <= 0 "
                "(use reduction=mean)"
            )
        return np.exp(np.bincount(groups.inverse, weights=np.log(values), minlength=groups.num) / groups.counts)
    raise MetricInputError(f"unknown score reduction {reduction!r}; expected 'mean' or 'geometric'")


def group_label(labels: np.ndarray, groups: Groups, consistent: bool = False, what: str = "labels") -> np.ndarray:
    """Per-group max of 0/1 labels; with ``consistent`` raise if a group mixes values."""
    labels = np.asarray(labels).reshape(-1).astype(np.int64)
    top = np.zeros(groups.num, dtype=np.int64)
    np.maximum.at(top, groups.inverse, labels)
    if consistent:
        low = np.ones(groups.num, dtype=np.int64)
        np.minimum.at(low, groups.inverse, labels)
        mixed = np.flatnonzero(low != top)
        if mixed.size:
            raise MetricInputError(
                f"{what} differ within {mixed.size} group(s); every image of an object needs the same value"
            )
    return top


def group_maps(maps: np.ndarray, masks: np.ndarray, groups: Groups) -> tuple[np.ndarray, np.ndarray]:
    """Per-group mean map (float32) and max mask (bool) of (N, H, W) stacks (memmap-friendly)."""
    shape = tuple(maps.shape[1:])
    fused_maps = np.empty((groups.num, *shape), dtype=np.float32)
    fused_masks = np.empty((groups.num, *shape), dtype=bool)
    for g, idx in enumerate(groups.members()):
        fused_maps[g] = np.asarray(maps[idx], dtype=np.float32).mean(axis=0)
        fused_masks[g] = np.asarray(masks[idx]).astype(bool).any(axis=0)
    return fused_maps, fused_masks
