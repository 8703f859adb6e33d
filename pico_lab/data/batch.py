"""Named batch fields shared by every datamodule, model and metric.

A batch is a plain ``dict`` (so the default collate and Lightning handle it). Tensors:

- ``image``        (B, 3, H, W) float32 in [0, 1]
- ``mask``         (B, 1, H, W) float32 in {0, 1}; zeros for normal images
- ``label``        (B,) int64, image-level anomaly (mask non-empty)
- ``object_label`` (B,) int64, object-level anomaly (the object is defective)

Lists of strings (one per sample): ``category``, ``object``, ``view``, ``illumination``,
``path``, ``mask_path`` (empty string when there is no mask file).

Model outputs add ``anomaly_map`` (B, 1, H, W), ``pred_score`` (B,) and ``uncertainty`` (B,).
"""

from __future__ import annotations

TENSOR_FIELDS = ("image", "mask", "label", "object_label")
STRING_FIELDS = ("category", "object", "view", "illumination", "path", "mask_path")
OUTPUT_FIELDS = ("anomaly_map", "pred_score", "uncertainty")
BATCH_FIELDS = TENSOR_FIELDS + STRING_FIELDS


def missing_fields(batch: dict, fields: tuple[str, ...]) -> list[str]:
    """Names in ``fields`` that ``batch`` lacks."""
    return [name for name in fields if name not in batch]


def require_fields(batch: dict, fields: tuple[str, ...], reader: str) -> None:
    """Raise a clear error when ``reader`` needs fields the batch does not carry."""
    missing = missing_fields(batch, fields)
    if missing:
        raise KeyError(f"{reader} reads batch fields {missing} but the batch has {sorted(batch)}")
