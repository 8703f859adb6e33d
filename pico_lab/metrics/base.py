"""``PredictionMetric``: a ``torchmetrics.Metric`` fed from named batch fields.

Each metric declares the batch fields it reads (``fields``); ``update(batch)`` appends them to
list states reduced by concatenation (``dist_reduce_fx="cat"``), so states sync across DDP ranks
and the result does not depend on how the data was split into batches. String fields are stored
as stable 64-bit keys (:mod:`pico_lab.metrics.keys`). ``compute()`` returns a dict of plain
floats (``None`` where undefined).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch
from torch import Tensor
from torchmetrics import Metric
from torchmetrics.utilities.data import dim_zero_cat

from pico_lab.data.batch import require_fields
from pico_lab.metrics.arrays import PredictionArrays
from pico_lab.metrics.errors import MetricInputError, check_same_shape
from pico_lab.metrics.keys import stable_keys

#: batch field -> (state name, what the batch must also carry)
FIELD_STATES: dict[str, tuple[str, tuple[str, ...]]] = {
    "pred_score": ("score", ()),
    "label": ("label", ()),
    "object_label": ("object_label", ()),
    "object": ("object_key", ()),
    "view": ("view_key", ("object",)),
    "anomaly_map": ("anomaly_map", ()),
    "mask": ("mask", ()),
}
MAP_DTYPES = {"float16": torch.float16, "float32": torch.float32}


def _as_maps(value: Tensor, name: str) -> Tensor:
    value = torch.as_tensor(value).detach().cpu()
    if value.ndim == 4 and value.shape[1] == 1:
        value = value[:, 0]
    if value.ndim != 3:
        raise MetricInputError(f"{name} must be (B, 1, H, W) or (B, H, W), got shape {tuple(value.shape)}")
    return value


class PredictionMetric(Metric):
    """Base class: declared fields, cat-reduced list states, ``compute_from(arrays)`` in subclasses."""

    fields: tuple[str, ...] = ()
    full_state_update = False

    def __init__(self, map_dtype: str = "float16", object_reduction: str = "mean", **kwargs) -> None:
        super().__init__(**kwargs)
        unknown = [f for f in self.fields if f not in FIELD_STATES]
        if unknown:
            raise MetricInputError(f"{type(self).__name__} declares unknown fields {unknown}")
        if map_dtype not in MAP_DTYPES:
            raise MetricInputError(f"map_dtype must be one of {sorted(MAP_DTYPES)}, got {map_dtype!r}")
        self.map_dtype = map_dtype
        self.object_reduction = object_reduction
        for field in self.fields:
            self.add_state(FIELD_STATES[field][0], default=[], dist_reduce_fx="cat")

    def _required(self) -> tuple[str, ...]:
        extra = [e for f in self.fields for e in FIELD_STATES[f][1]]
        return tuple(dict.fromkeys((*self.fields, *extra)))

    def update(self, batch: Mapping) -> None:
        """Append this metric's fields of one batch (tensors may be on any device)."""
        name = type(self).__name__
        require_fields(batch, self._required(), name)
        rows: dict[str, Tensor] = {}
        for field in self.fields:
            rows[FIELD_STATES[field][0]] = self._convert(field, batch, name)
        sizes = {k: len(v) for k, v in rows.items()}
        if len(set(sizes.values())) > 1:
            raise MetricInputError(f"{name}: batch fields differ in length: {sizes}")
        if "anomaly_map" in rows and "mask" in rows:
            check_same_shape("anomaly_map", rows["anomaly_map"], "mask", rows["mask"])
        for state, value in rows.items():
            getattr(self, state).append(value)

    def _convert(self, field: str, batch: Mapping, name: str) -> Tensor:
        value = batch[field]
        if field in ("object", "view"):
            category = list(batch.get("category", [""] * len(value)))
            columns = [category, list(batch["object"])] + ([list(value)] if field == "view" else [])
            return torch.from_numpy(stable_keys(*columns))
        if field == "pred_score":
            value = torch.as_tensor(value).detach().cpu().to(torch.float64).reshape(-1)
            if not torch.isfinite(value).all():
                bad = int((~torch.isfinite(value)).sum())
                raise MetricInputError(f"{name}: pred_score holds {bad} NaN/inf value(s); scores must be finite")
            return value
        if field in ("label", "object_label"):
            value = torch.as_tensor(value).detach().cpu().reshape(-1)
            if not ((value == 0) | (value == 1)).all():
                raise MetricInputError(f"{name}: {field} must be 0/1, found {torch.unique(value)[:5].tolist()}")
            return value.to(torch.int64)
        if field == "anomaly_map":
            maps = _as_maps(value, "anomaly_map").to(MAP_DTYPES[self.map_dtype])
            if not torch.isfinite(maps).all():
                raise MetricInputError(
                    f"{name}: anomaly_map holds NaN/inf (or values beyond the {self.map_dtype} range); "
                    "maps must be finite"
                )
            return maps
        return (_as_maps(value, "mask") > 0.5).to(torch.uint8)  # mask

    def arrays(self) -> PredictionArrays:
        """The accumulated (and, under DDP, synced) states as numpy arrays."""
        out = {}
        for field in self.fields:
            state = FIELD_STATES[field][0]
            value = getattr(self, state)
            if isinstance(value, list) and not value:
                raise MetricInputError(f"{type(self).__name__}.compute() called before any update()")
            out[state] = dim_zero_cat(value).numpy() if isinstance(value, list) else value.cpu().numpy()
        return PredictionArrays(object_reduction=self.object_reduction, **out)

    def compute(self) -> dict[str, float | None]:
        return self.compute_from(self.arrays())

    def compute_from(self, arrays: PredictionArrays) -> dict[str, float | None]:  # pragma: no cover
        raise NotImplementedError

    @staticmethod
    def union_fields(metrics: Sequence[PredictionMetric]) -> tuple[str, ...]:
        return tuple(dict.fromkeys(f for m in metrics for f in m.fields))


def as_float(value: float | np.floating | None) -> float | None:
    return None if value is None else float(value)
