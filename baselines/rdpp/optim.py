"""RD++'s official optimiser: Adam with one learning rate per parameter group (``main.py``).

The official code uses two Adam optimisers with betas (0.5, 0.999): lr 1e-3 for the multi-projection
layer and 5e-3 for the OCBE + student. One Adam with two parameter groups is the same update.
Parameters name their group with an ``lr_group`` attribute (set by :class:`baselines.rdpp.model.RDPP`);
untagged parameters take ``lr``. Use it as a Hydra partial: ``optimizer(params)``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import torch
from torch import nn


def grouped_adam(
    params: Iterable[nn.Parameter],
    lr: float = 5e-3,
    group_lrs: Mapping[str, float] | None = None,
    betas: Sequence[float] = (0.5, 0.999),
    weight_decay: float = 0.0,
) -> torch.optim.Adam:
    """Adam whose parameters tagged ``p.lr_group = name`` get ``group_lrs[name]`` (others ``lr``)."""
    group_lrs = dict(group_lrs or {})
    groups: dict[str, list[nn.Parameter]] = {}
    for p in params:
        groups.setdefault(getattr(p, "lr_group", ""), []).append(p)
    unknown = sorted(name for name in groups if name and name not in group_lrs)
    if unknown:
        raise ValueError(
            f"grouped_adam: parameters tagged with lr_group {unknown} but group_lrs has {sorted(group_lrs)}"
        )
    param_groups = [{"params": ps, "lr": group_lrs.get(name, lr)} for name, ps in groups.items()]
    return torch.optim.Adam(param_groups, lr=lr, betas=tuple(betas), weight_decay=weight_decay)
