"""What makes a starting view hard, decided from ground truth only (no model picks its own test cases).

Recorded views (:mod:`plugins.envs.replay`) are measured by :func:`view_stats`, from the RGB image and
ground-truth masks:

- ``defect_pixels``: visible defect pixels (occlusion-aware segmentation; 0 when self-occluded),
- ``defect_glare``: the fraction of those pixels washed out by glare (every channel >= ``glare_level``),
- ``defect_shadow``: the fraction of those pixels in cast shadow (only with a shadowless render: on recorded
  data a dark defect and a shadowed one look alike, so it is 0 there),
- ``object_glare``: the fraction of object pixels washed out by glare,
- ``object_shadow``: the fraction of object pixels in hard shadow. With a render of the same view
  without shadows (the simulator can make one) a pixel is in cast shadow when its luma drops by at
  least ``shadow_drop`` (relative), and — given a render under a neutral reference light too — in
  attached shadow when it is deep dark (luma at most ``shadow_level``) but not under the reference;
  without them (recorded data) when its luma is at most ``shadow_level``.

Simulated views (:mod:`plugins.envs.sim_arm`) are measured per pixel by :mod:`pico_lab.sim.well_lit`
instead (saturated, below an absolute ``brightness_floor``, or in attached / cast shadow judged from the
surface's orientation to the light, never from its colour); their statistics carry ``defect_well_lit`` (the
defect pixels that are none of these) and ``defect_washed_out`` (the share that is).

A defective object's view is hard when the defect is hidden (``defect_pixels < hidden_pixels``:
``occluded``, kind ``hidden``) or in view (at least ``hidden_pixels``) but mostly washed out — kind
``washed_out``, reason ``glare`` or ``shadow`` (whichever share is larger). Measured per pixel (simulator):
``defect_washed_out >= washed_out_fraction``; recorded data: ``defect_glare >= defect_glare_fraction`` or
``defect_shadow >= defect_shadow_fraction``. It is *solvable* when some candidate pose shows the defect
clearly: at least ``well_lit_pixels`` well-lit defect pixels (simulator), or at least ``visible_pixels`` defect
pixels neither under the glare nor in shadow (recorded data). A normal object's view is hard (kind
``nuisance``) under strong glare (``object_glare >= object_glare_fraction``) or strong shadow
(``object_shadow >= object_shadow_fraction``). No model is involved.

Defective cases follow the data set's defect-type proportions (:func:`type_quotas`). The search that applies these
rules, the same for every environment, is :class:`pico_lab.active.case_search.HardCaseSearch`.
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
    defect_shadow_fraction: float = 0.5
    object_glare_fraction: float = 0.03
    object_shadow_fraction: float = 0.3
    require_solvable: bool = True  # defective cases need a candidate pose where the defect is visible
    # per-pixel lighting of simulated views (pico_lab.sim.well_lit)
    saturation_level: int = 250  # any channel or the luma at least this: saturated
    brightness_floor: float = 10.0  # luma below this: too dark to carry the defect's appearance
    shadow_irradiance: float = 0.1  # white-albedo irradiance below this share of the key light's: in shadow
    well_lit_pixels: int = 200  # solvable: some candidate pose shows this many well-lit defect pixels
    washed_out_fraction: float = 0.5  # washed out: at least this share of the visible defect pixels is not well lit

    def levels(self):
        """The per-pixel thresholds as :class:`pico_lab.sim.well_lit.LightingLevels`."""
        from pico_lab.sim.well_lit import LightingLevels

        return LightingLevels(self.saturation_level, self.brightness_floor, self.shadow_irradiance)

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
    reference: np.ndarray | None = None,
) -> dict:
    """Ground-truth statistics of one view (see the module docstring); masks are (H, W) bool.

    ``reference``: the same view under a neutral light (the simulator renders one): then a pixel is in shadow
    also when it is deep dark (luma <= ``shadow_level``) here but not under the reference (attached shadow:
    a surface turned away from the light), and under glare only when it is not saturated there too — so a
    dark or white surface is not mistaken for a lighting problem."""
    for name, image in (("rgb", rgb), ("shadowless", shadowless), ("reference", reference)):
        if image is not None and (image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8):
            raise ValueError(
                f"view_stats: {name} must be an (H, W, 3) uint8 RGB image, got {image.shape} {image.dtype}"
            )
    glare = rgb.min(axis=2) >= criteria.glare_level
    luma = rgb.astype(np.float32) @ LUMA
    dark = luma <= criteria.shadow_level
    if reference is not None:
        glare &= reference.min(axis=2) < criteria.glare_level
        dark &= (reference.astype(np.float32) @ LUMA) > criteria.shadow_level
    if shadowless is None:
        shadow = dark
    else:
        lit = shadowless.astype(np.float32) @ LUMA
        cast = (lit - luma) >= criteria.shadow_drop * np.maximum(lit, 1.0)
        shadow = cast | dark if reference is not None else cast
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
        # without a shadowless render a dark defect cannot be told from a shadowed one: no defect shadow then
        in_shadow = (shadow & defect_mask).sum() if shadowless is not None else 0
        stats["defect_shadow"] = round(float(in_shadow / n_defect), 4) if n_defect else 0.0
    return stats


def defect_visible(stats: dict, criteria: HardCaseCriteria) -> bool:
    """The defect is clearly in view: at least ``well_lit_pixels`` well-lit defect pixels when measured per
    pixel (simulator), else at least ``visible_pixels`` defect pixels neither washed out by glare nor lost in
    shadow (recorded data)."""
    if "defect_well_lit" in stats:
        return int(stats["defect_well_lit"]) >= criteria.well_lit_pixels
    return (
        stats.get("defect_pixels", 0) >= criteria.visible_pixels
        and stats.get("defect_glare", 0.0) < criteria.defect_glare_fraction
        and stats.get("defect_shadow", 0.0) < criteria.defect_shadow_fraction
    )


def hard_reason(stats: dict, label: int, criteria: HardCaseCriteria) -> str | None:
    """Why this view is hard for an object of ``label`` (None: it is not hard)."""
    if label:
        if stats.get("defect_pixels", 0) < criteria.hidden_pixels:
            return "occluded"
        if "defect_washed_out" in stats:
            if stats["defect_washed_out"] < criteria.washed_out_fraction:
                return None
            return "glare" if stats.get("defect_glare", 0.0) >= stats.get("defect_shadow", 0.0) else "shadow"
        if stats.get("defect_glare", 0.0) >= criteria.defect_glare_fraction:
            return "glare"
        if stats.get("defect_shadow", 0.0) >= criteria.defect_shadow_fraction:
            return "shadow"
        return None
    if stats["object_glare"] >= criteria.object_glare_fraction:
        return "glare"
    if stats["object_shadow"] >= criteria.object_shadow_fraction:
        return "shadow"
    return None


def pick_hard_start(
    per_pose: dict[str, dict],
    label: int,
    criteria: HardCaseCriteria,
    rng: np.random.Generator,
    kinds: tuple[str, ...] | None = None,
) -> tuple[str, str] | None:
    """(pose key, reason) of a hard starting view drawn with ``rng``; None when there is none (or,
    for a defective object, when no pose shows the defect and solvability is required).

    ``kinds``: the hard-case kinds wanted, in order of preference (the first kind with a hard view wins)."""
    from pico_lab.active.cases import kind_of

    if label and criteria.require_solvable and not any(defect_visible(s, criteria) for s in per_pose.values()):
        return None
    hard = [(key, reason) for key, s in per_pose.items() if (reason := hard_reason(s, label, criteria))]
    for kind in kinds or (None,):
        pool = [h for h in hard if kind is None or kind_of(label, h[1]) == kind]
        if pool:
            return pool[int(rng.integers(len(pool)))]
    return None


KINDS = ("hidden", "washed_out", "nuisance")


def kind_quotas(num_cases: int) -> dict[str, int]:
    """Cases wanted per kind: half normal (``nuisance``), the defective half split between ``hidden`` and
    ``washed_out`` — each kind at least a quarter of the cases."""
    defective = num_cases // 2
    return {"hidden": defective - defective // 2, "washed_out": defective // 2, "nuisance": num_cases - defective}


def lacking_kinds(quotas: dict[str, int], counts: dict[str, int], label: int) -> tuple[str, ...]:
    """The kinds of ``label`` still short of their quota, the most lacking first."""
    mine = ("hidden", "washed_out") if label else ("nuisance",)
    short = [k for k in mine if counts.get(k, 0) < quotas.get(k, 0)]
    return tuple(sorted(short, key=lambda k: counts.get(k, 0) - quotas[k]))


def largest_remainder(total: int, shares: dict[str, float]) -> dict[str, int]:
    """``total`` split in proportion to ``shares`` (Hamilton's largest-remainder method; ties by order)."""
    weight = sum(max(float(v), 0.0) for v in shares.values())
    if total < 0 or weight <= 0:
        raise ValueError(f"largest_remainder: need total >= 0 and a positive share, got {total}, {shares}")
    exact = {k: total * max(float(v), 0.0) / weight for k, v in shares.items()}
    out = {k: int(np.floor(v)) for k, v in exact.items()}
    order = sorted(exact, key=lambda k: -(exact[k] - out[k]))
    for k in order[: total - sum(out.values())]:
        out[k] += 1
    return out


def type_quotas(num_defective: int, shares: dict[str, float]) -> dict[str, int]:
    """Defective cases wanted per defect type, in proportion to ``shares`` (the data set's type counts).

    No type with a positive share is left out when there are at least as many cases as such types: each then
    gets at least one (taken from the type with the most cases)."""
    present = {k: v for k, v in shares.items() if v > 0}
    if not present:
        raise ValueError(f"type_quotas: no defect type has a positive share ({shares})")
    quotas = largest_remainder(num_defective, present)
    if num_defective >= len(present):
        for kind in [k for k in present if quotas[k] == 0]:
            donor = max(quotas, key=lambda k: (quotas[k], present[k]))
            quotas[donor] -= 1
            quotas[kind] = 1
    return {k: quotas.get(k, 0) for k in shares}


def lacking_types(quotas: dict[str, int], counts: dict[str, int], available: tuple[str, ...] | list[str]) -> list[str]:
    """The defect types of ``available`` still short of their quota, the most lacking first (ties by quota order)."""
    order = list(quotas)
    short = [k for k in order if k in available and counts.get(k, 0) < quotas[k]]
    return sorted(short, key=lambda k: (counts.get(k, 0) - quotas[k], order.index(k)))
