"""What makes a starting view hard, decided from ground truth only (issue #8, item 5).

Per view the generator measures, from the rendered (or recorded) RGB image and ground-truth masks:

- ``defect_pixels``: visible defect pixels (occlusion-aware segmentation; 0 when self-occluded),
- ``defect_glare``: the fraction of those pixels washed out by glare (every channel >= ``glare_level``),
- ``object_glare``: the fraction of object pixels washed out by glare,
- ``object_shadow``: the fraction of object pixels in hard (cast) shadow. With a render of the same
  view without shadows (the simulator can make one) a pixel is in cast shadow when its luma drops
  by at least ``shadow_drop`` (relative); without one (recorded data) when its luma is at most
  ``shadow_level``.

A defective object's view is hard when the defect is hidden (``defect_pixels < hidden_pixels``:
``occluded``) or mostly under the glare (``defect_glare >= defect_glare_fraction``: ``glare``); it is
*solvable* when some candidate pose shows the defect (at least ``visible_pixels``, not under the glare). A normal
object's view is hard under strong glare (``object_glare >= object_glare_fraction``) or strong shadow
(``object_shadow >= object_shadow_fraction``). No model is involved.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

LUMA = np.array([0.299, 0.587, 0.114])  # ITU-R BT.601 luma weights


@dataclass(frozen=True)
class HardCaseCriteria:
    """Thresholds of the ground-truth hardness test (pixel levels on 0..255)."""

    glare_level: int = 245
    shadow_level: int = 35
    shadow_drop: float = 0.5
    hidden_pixels: int = 20  # fewer visible defect pixels: the defect is hidden (self-occlusion)
    visible_pixels: int = 60  # a defect this large (and not under the glare) counts as visible
    defect_glare_fraction: float = 0.5
    object_glare_fraction: float = 0.03
    object_shadow_fraction: float = 0.3
    require_solvable: bool = True  # defective cases need a candidate pose where the defect is visible

    @classmethod
    def from_dict(cls, values: dict | None, where: str = "criteria") -> HardCaseCriteria:
        values = dict(values or {})
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {unknown}; known keys: {', '.join(sorted(known))}")
        return cls(**values)


def view_stats(
    rgb: np.ndarray,
    defect_mask: np.ndarray | None,
    object_mask: np.ndarray | None,
    criteria: HardCaseCriteria,
    shadowless: np.ndarray | None = None,
) -> dict:
    """Ground-truth statistics of one view (see the module docstring); masks are (H, W) bool."""
    for name, image in (("rgb", rgb), ("shadowless", shadowless)):
        if image is not None and (image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8):
            raise ValueError(
                f"view_stats: {name} must be an (H, W, 3) uint8 RGB image, got {image.shape} {image.dtype}"
            )
    glare = rgb.min(axis=2) >= criteria.glare_level
    luma = rgb.astype(np.float32) @ LUMA
    if shadowless is None:
        shadow = luma <= criteria.shadow_level
    else:
        lit = shadowless.astype(np.float32) @ LUMA
        shadow = (lit - luma) >= criteria.shadow_drop * np.maximum(lit, 1.0)
    region = object_mask if object_mask is not None else np.ones(rgb.shape[:2], bool)
    n_region = max(int(region.sum()), 1)
    stats = {
        "object_pixels": int(region.sum()),
        "object_glare": round(float((glare & region).sum() / n_region), 4),
        "object_shadow": round(float((shadow & region).sum() / n_region), 4),
    }
    if defect_mask is not None:
        n_defect = int(defect_mask.sum())
        stats["defect_pixels"] = n_defect
        stats["defect_glare"] = round(float((glare & defect_mask).sum() / n_defect), 4) if n_defect else 0.0
    return stats


def defect_visible(stats: dict, criteria: HardCaseCriteria) -> bool:
    return (
        stats.get("defect_pixels", 0) >= criteria.visible_pixels
        and stats.get("defect_glare", 0.0) < criteria.defect_glare_fraction
    )


def hard_reason(stats: dict, label: int, criteria: HardCaseCriteria) -> str | None:
    """Why this view is hard for an object of ``label`` (None: it is not hard)."""
    if label:
        if stats.get("defect_pixels", 0) < criteria.hidden_pixels:
            return "occluded"
        if stats.get("defect_glare", 0.0) >= criteria.defect_glare_fraction:
            return "glare"
        return None
    if stats["object_glare"] >= criteria.object_glare_fraction:
        return "glare"
    if stats["object_shadow"] >= criteria.object_shadow_fraction:
        return "shadow"
    return None


def pick_hard_start(
    per_pose: dict[str, dict], label: int, criteria: HardCaseCriteria, rng: np.random.Generator
) -> tuple[str, str] | None:
    """(pose key, reason) of a hard starting view drawn with ``rng``; None when there is none (or,
    for a defective object, when no pose shows the defect and solvability is required)."""
    if label and criteria.require_solvable and not any(defect_visible(s, criteria) for s in per_pose.values()):
        return None
    hard = [(key, reason) for key, s in per_pose.items() if (reason := hard_reason(s, label, criteria))]
    if not hard:
        return None
    return hard[int(rng.integers(len(hard)))]
