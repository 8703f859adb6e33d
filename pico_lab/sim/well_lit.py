"""Which pixels of a rendered view are well lit: neither saturated, nor too dark, nor in shadow.

A defect can only be seen where the camera image carries its appearance. Per pixel of a view under a
light rig this module decides:

``saturated``  any channel >= ``saturation_level`` or luma >= ``saturation_level`` (8-bit clipping: the
               appearance is lost in the highlight);
``dark``       luma < ``brightness_floor``: too little signal, whatever the reason (an absolute floor);
``attached``   attached shadow: the surface receives (almost) no direct light because of its orientation;
``cast``       cast shadow: it would receive direct light, but another surface blocks it.

The shadow tests are judged from geometry and the rig, never from the surface's colour, so a dark
surface that faces the light is *not* in shadow (the reflected radiance of a Lambertian surface is
albedo x irradiance, Pharr, Jakob & Humphreys, *Physically Based Rendering*, 4th ed., §4.3 and §9.2;
dividing out the albedo leaves the irradiance E = sum_l I_l max(0, n.l_l) spot_l(x) vis_l(x), which
depends only on the surface's orientation to each light and on occluders). The simulator gives E
directly: the same view rendered with every material forced to white, matte and non-emissive, the
texture off, only the rig's lights with their ambient and specular terms off (no headlight), once
with shadows (E1: what the camera image is lit by) and once without (E0: the n.l and spot-cone terms
only). With ``E_key`` the diffuse luma of the rig's brightest light (what a surface squarely facing it
receives), a pixel is in shadow where E1 < ``shadow_irradiance`` x E_key, and that shadow is

- attached where E0 is below that level too (facing away, n.l <= 0, at grazing incidence, or outside a
  spot's cone: no direct light whatever blocks it),
- cast where E0 is not (lit by its orientation, blocked by an occluder).

E1 decides (MuJoCo lights a shadow-casting spot through its shadow map, which can differ from the plain
cone at the cone's rim); E0 only names the cause.

A pixel is ``washed_out`` when it is saturated, dark, or in either shadow; a pixel is ``well_lit``
otherwise. For the missing-part defect the mask marks where the part would be seen. Its absence shows
unless neither state carries appearance there, so such a pixel counts as well lit where either the surface
the camera sees (what lies behind the part) or the part's own surface (drawn as a ghost, as a normal
object shows it) is well lit (:func:`measure_view` with ``ghost_mask``).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

LUMA = np.array([0.299, 0.587, 0.114], np.float32)  # ITU-R BT.601 luma weights


@dataclass(frozen=True)
class LightingLevels:
    """Thresholds of the per-pixel test (8-bit levels; ``shadow_irradiance`` relative to the key light)."""

    saturation_level: int = 250
    brightness_floor: float = 10.0
    shadow_irradiance: float = 0.1

    def __post_init__(self) -> None:
        if not 0 < self.saturation_level <= 255:
            raise ValueError(f"saturation_level must be in 1..255, got {self.saturation_level}")
        if not 0 <= self.brightness_floor < 255:
            raise ValueError(f"brightness_floor must be in 0..254, got {self.brightness_floor}")
        if not 0 < self.shadow_irradiance < 1:
            raise ValueError(f"shadow_irradiance must be in (0, 1), got {self.shadow_irradiance}")


@dataclass
class PixelLighting:
    """Boolean (H, W) maps of one view (see the module docstring)."""

    saturated: np.ndarray
    dark: np.ndarray
    attached: np.ndarray
    cast: np.ndarray

    @property
    def shadow(self) -> np.ndarray:
        return self.attached | self.cast

    @property
    def washed_out(self) -> np.ndarray:
        return self.saturated | self.dark | self.attached | self.cast

    @property
    def well_lit(self) -> np.ndarray:
        return ~self.washed_out


def luma(rgb: np.ndarray) -> np.ndarray:
    """BT.601 luma of an (H, W, 3) image, float32 on the image's scale."""
    return rgb.astype(np.float32) @ LUMA


def classify(
    rgb: np.ndarray, irradiance_free: np.ndarray, irradiance_shadowed: np.ndarray, key: float, levels: LightingLevels
) -> PixelLighting:
    """Per-pixel lighting of ``rgb`` (uint8) from the white renders without / with shadows (luma, 0..255).

    ``key``: the rig's brightest diffuse luma on 0..1 (:func:`key_irradiance`)."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"classify: rgb must be an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
    if irradiance_free.shape != rgb.shape[:2] or irradiance_shadowed.shape != rgb.shape[:2]:
        raise ValueError(
            f"classify: irradiance maps {irradiance_free.shape} / {irradiance_shadowed.shape} must match the image "
            f"{rgb.shape[:2]}"
        )
    y = luma(rgb)
    saturated = (rgb.max(axis=2) >= levels.saturation_level) | (y >= levels.saturation_level)
    dark = y < levels.brightness_floor
    level = levels.shadow_irradiance * max(float(key), 1e-6) * 255.0
    shadow = irradiance_shadowed < level
    attached = shadow & (irradiance_free < level)
    return PixelLighting(saturated, dark, attached, shadow & ~attached)


def key_irradiance(model: mujoco.MjModel) -> float:
    """Diffuse luma (0..1) of the brightest active light: what a surface squarely facing it receives."""
    active = np.flatnonzero(model.light_active)
    if not len(active):
        raise ValueError("key_irradiance: no light is active; switch a rig on first")
    return float((model.light_diffuse[active] @ LUMA).max())


def draw_irradiance(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    scene: mujoco.MjvScene,
    context: mujoco.MjrContext,
    camera: mujoco.MjvCamera,
    option: mujoco.MjvOption,
    size: int,
    shadows: bool,
) -> np.ndarray:
    """Luma (0..255, float32) of a ``size`` x ``size`` offscreen view with white matte materials, no texture,
    no emission or reflection, only the active lights' diffuse terms (ambient and specular off), shadows on or
    off. The scene's geoms and lights are changed after :func:`mujoco.mjv_updateScene`: the model is untouched.
    The caller's OpenGL context must be current."""
    mujoco.mjv_updateScene(model, data, option, None, camera, mujoco.mjtCatBit.mjCAT_ALL, scene)
    for i in range(scene.ngeom):
        geom = scene.geoms[i]
        geom.rgba[:3] = 1.0
        geom.emission = 0.0
        geom.specular = 0.0
        geom.reflectance = 0.0
        geom.matid = -1
        geom.texid = -1
    for i in range(scene.nlight):
        light = scene.lights[i]
        light.ambient[:] = 0.0
        light.specular[:] = 0.0
        if not shadows:
            light.castshadow = 0
    flags = scene.flags
    saved = [int(flags[f]) for f in _FLAGS]
    flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 0
    flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 0
    flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(shadows)
    flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    rect = mujoco.MjrRect(0, 0, size, size)
    buffer = np.empty((size, size, 3), np.uint8)
    try:
        mujoco.mjr_render(rect, scene, context)
        mujoco.mjr_readPixels(buffer, None, rect, context)
    finally:
        for f, value in zip(_FLAGS, saved):
            flags[f] = value
    return luma(np.flipud(buffer))


_FLAGS = (
    mujoco.mjtRndFlag.mjRND_SEGMENT,
    mujoco.mjtRndFlag.mjRND_IDCOLOR,
    mujoco.mjtRndFlag.mjRND_SHADOW,
    mujoco.mjtRndFlag.mjRND_REFLECTION,
)


def irradiance_render(renderer, shadows: bool, ghosts: bool = False) -> np.ndarray:
    """:func:`draw_irradiance` of a :class:`pico_lab.sim.render.CellRenderer`'s view (its camera and the geom
    groups of its RGB pass; ``ghosts``: the removed parts drawn too, as its mask pass has them)."""
    renderer._gl.make_current()
    cell = renderer.cell
    option = renderer._mask_option if ghosts else renderer._rgb_option
    return draw_irradiance(
        cell.model, cell.data, renderer._scene, renderer._con, renderer._camera, option, renderer.size, shadows
    )


def _ghost_rgb(renderer) -> np.ndarray:
    """The camera image with the removed parts drawn (the normal object's appearance there)."""
    return renderer._draw(renderer._mask_option, segment=False).copy()


def measure_view(
    renderer, levels: LightingLevels, ghost_mask: np.ndarray | None = None, split_shadows: bool = True
) -> tuple[np.ndarray, PixelLighting]:
    """(RGB image, per-pixel lighting) of the renderer's current view under the active lights.

    ``ghost_mask``: pixels of a missing part; where the part itself (drawn as a ghost) is well lit they count as
    well lit. ``split_shadows`` False skips the shadowless render: every shadow pixel is then called ``cast``
    (attached and cast are not told apart; their union is the same)."""
    model = renderer.cell.model
    key = key_irradiance(model)

    def lighting(rgb: np.ndarray, ghosts: bool) -> PixelLighting:
        shadowed = irradiance_render(renderer, True, ghosts)
        free = irradiance_render(renderer, False, ghosts) if split_shadows else np.full_like(shadowed, 255.0)
        return classify(rgb, free, shadowed, key, levels)

    rgb = renderer.rgb()
    seen = lighting(rgb, False)
    if ghost_mask is not None and (ghost_mask & seen.washed_out).any():  # else nothing to rescue: not drawn
        rescued = ghost_mask & lighting(_ghost_rgb(renderer), True).well_lit
        seen = PixelLighting(*(flags & ~rescued for flags in (seen.saturated, seen.dark, seen.attached, seen.cast)))
    return rgb, seen


def lighting_stats(lighting: PixelLighting, defect_mask: np.ndarray | None, object_mask: np.ndarray | None) -> dict:
    """Counts and shares of one view: over the object's pixels (``object_*``) and the defect's (``defect_*``).

    ``defect_glare`` is the saturated share, ``defect_shadow`` the share dark or in shadow, ``defect_washed_out``
    their union; ``defect_well_lit`` the number of defect pixels that are none of these."""
    region = object_mask if object_mask is not None else np.ones(lighting.saturated.shape, bool)
    n_region = max(int(region.sum()), 1)
    dark_or_shadow = lighting.dark | lighting.shadow
    stats = {
        "object_pixels": int(region.sum()),
        "object_glare": round(float((lighting.saturated & region).sum() / n_region), 4),
        "object_shadow": round(float((dark_or_shadow & region).sum() / n_region), 4),
    }
    if defect_mask is not None:
        n = int(defect_mask.sum())

        def share(flags: np.ndarray) -> float:
            return round(float((flags & defect_mask).sum() / n), 4) if n else 0.0

        stats.update(
            {
                "defect_pixels": n,
                "defect_well_lit": int((lighting.well_lit & defect_mask).sum()),
                "defect_washed_out": share(lighting.washed_out),
                "defect_glare": share(lighting.saturated),
                "defect_shadow": share(dark_or_shadow),
                "defect_dark": share(lighting.dark),
                "defect_attached": share(lighting.attached),
                "defect_cast": share(lighting.cast),
            }
        )
    return stats
