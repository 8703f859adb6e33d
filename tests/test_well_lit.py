"""The per-pixel well-lit measure (pico_lab/sim/well_lit.py) on a tiny MuJoCo scene and on arrays."""

from __future__ import annotations

import os

import mujoco
import numpy as np
import pytest

from pico_lab.sim.well_lit import LightingLevels, classify, draw_irradiance, key_irradiance, lighting_stats

SIZE = 64
# The camera looks along +y. One directional light shines along +x (from the left); the headlight adds only
# ambient light, which makes the turned-away panel bright in the camera image all the same.
# "away": a white panel turned towards the camera and away from the light (normal (0.7, -0.7, 0));
# "dark": a near-black panel turned towards the camera and the light (normal (-0.7, -0.7, 0));
# "lit": a white panel facing the camera and, at 45 degrees, the light, with "blocker" between it and the light.
SCENE = f"""
<mujoco>
  <visual>
    <global offwidth="{SIZE}" offheight="{SIZE}"/>
    <headlight active="1" ambient="0.35 0.35 0.35" diffuse="0 0 0" specular="0 0 0"/>
    <quality shadowsize="512" offsamples="0"/>
  </visual>
  <worldbody>
    <camera name="cam" pos="0 -0.7 0" xyaxes="1 0 0 0 0 1" fovy="60"/>
    <light name="key" type="directional" pos="-1 0 0" dir="1 0 0" diffuse="1 1 1" specular="0 0 0"
           ambient="0 0 0" castshadow="true"/>
    <geom name="away" type="box" size="0.12 0.002 0.12" pos="0.2 0 0.15" euler="0 0 45" rgba="1 1 1 1"/>
    <geom name="dark" type="box" size="0.12 0.002 0.12" pos="-0.2 0 0.15" euler="0 0 -45" rgba="0.08 0.08 0.08 1"/>
    <geom name="lit" type="box" size="0.12 0.002 0.12" pos="0.0 0.1 -0.2" euler="0 0 -45" rgba="1 1 1 1"/>
    <geom name="blocker" type="box" size="0.01 0.2 0.2" pos="-0.35 0.1 -0.2" rgba="1 1 1 1"/>
  </worldbody>
</mujoco>
"""


def _interior(mask: np.ndarray) -> np.ndarray:
    """``mask`` without its rim (the pixels whose four neighbours are in it too): edge pixels mix faces."""
    inner = mask.copy()
    for axis in (0, 1):
        for shift in (-1, 1):
            inner &= np.roll(mask, shift, axis=axis)
    return inner


@pytest.fixture(scope="module")
def scene():
    """(model, data, rgb, irradiance without / with shadows, per-geom pixel masks) of the tiny scene."""
    backend = os.environ.get("MUJOCO_GL", "egl")
    gl = __import__(f"mujoco.{backend}", fromlist=["GLContext"]).GLContext(SIZE, SIZE)
    gl.make_current()
    model = mujoco.MjModel.from_xml_string(SCENE)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
    mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, context)
    scn = mujoco.MjvScene(model, maxgeom=100)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
    camera.fixedcamid = model.camera("cam").id
    option = mujoco.MjvOption()
    rect = mujoco.MjrRect(0, 0, SIZE, SIZE)

    def draw(segment: bool) -> np.ndarray:
        mujoco.mjv_updateScene(model, data, option, None, camera, mujoco.mjtCatBit.mjCAT_ALL, scn)
        scn.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = segment
        scn.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = segment
        scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = not segment
        image = np.empty((SIZE, SIZE, 3), np.uint8)
        mujoco.mjr_render(rect, scn, context)
        mujoco.mjr_readPixels(image, None, rect, context)
        return np.flipud(image).copy()

    try:
        rgb = draw(False)
        ids = draw(True).astype(int)
        segid = ids[..., 0] + ids[..., 1] * 256 + ids[..., 2] * 65536
        masks = {}
        for i in range(scn.ngeom):
            geom = scn.geoms[i]
            if geom.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                masks[model.geom(geom.objid).name] = _interior(segid == geom.segid + 1)
        free = draw_irradiance(model, data, scn, context, camera, option, SIZE, shadows=False)
        shadowed = draw_irradiance(model, data, scn, context, camera, option, SIZE, shadows=True)
        again = draw(False)
    finally:
        context.free()
        gl.free()
    return model, rgb, free, shadowed, masks, again


def test_a_surface_turned_away_from_the_light_is_in_attached_shadow_a_dark_one_facing_it_is_not(scene):
    model, rgb, free, shadowed, masks, _ = scene
    levels = LightingLevels(saturation_level=250, brightness_floor=10.0, shadow_irradiance=0.1)
    lighting = classify(rgb, free, shadowed, key_irradiance(model), levels)
    away, dark = masks["away"], masks["dark"]
    assert away.sum() > 80 and dark.sum() > 80
    luma = rgb.astype(float) @ [0.299, 0.587, 0.114]
    # the turned-away white panel is bright in the image (ambient light) but receives no direct light
    assert np.median(luma[away]) > 60
    assert lighting.attached[away].mean() > 0.95 and not lighting.cast[away].any()
    # the near-black panel is darker in the image than the turned-away one (and below the former "luma > 35"
    # test of an unspoilt pixel), yet it faces the light: not in shadow, and well lit above the floor
    assert np.median(luma[dark]) < min(35, np.median(luma[away]))
    assert not lighting.shadow[dark].any()
    assert lighting.well_lit[dark].mean() > 0.95
    stats = lighting_stats(lighting, dark, None)
    assert stats["defect_well_lit"] == int(lighting.well_lit[dark].sum()) and stats["defect_attached"] == 0.0


def test_a_surface_the_light_faces_behind_an_occluder_is_in_cast_shadow(scene):
    model, rgb, free, shadowed, masks, again = scene
    lighting = classify(rgb, free, shadowed, key_irradiance(model), LightingLevels())
    lit = masks["lit"]
    assert lit.sum() > 80
    assert np.median(free[lit]) > 0.5 * 255  # facing the light at 45 degrees: lit by its orientation ...
    assert lighting.cast[lit].mean() > 0.95 and not lighting.attached[lit].any()  # ... but the blocker shades it
    assert np.array_equal(again, rgb)  # the white passes leave the scene's own render untouched


def test_saturation_floor_and_shadow_levels_per_pixel():
    rgb = np.full((2, 4, 3), 120, np.uint8)
    rgb[0, 0] = (255, 40, 40)  # one channel clipped: saturated
    rgb[0, 1] = (8, 8, 8)  # below the floor: dark
    rgb[0, 2] = (250, 250, 250)
    lit = np.full((2, 4), 200.0)
    shadowed = lit.copy()
    shadowed[1, 0] = 24.0  # below 0.1 x the key's 255: shadow, and lit without shadows: cast
    shadowed[1, 1] = 26.0  # just above: lit
    free = lit.copy()
    free[1, 2] = shadowed[1, 2] = 10.0  # unlit with and without shadows: attached
    lighting = classify(rgb, free, shadowed, 1.0, LightingLevels(250, 10.0, 0.1))
    assert lighting.saturated.tolist() == [[True, False, True, False], [False] * 4]
    assert lighting.dark.tolist() == [[False, True, False, False], [False] * 4]
    assert lighting.cast.tolist() == [[False] * 4, [True, False, False, False]]
    assert lighting.attached.tolist() == [[False] * 4, [False, False, True, False]]
    assert lighting.well_lit.tolist() == [[False, False, False, True], [False, True, False, True]]
    dimmer = classify(rgb, free, shadowed, 0.2, LightingLevels(250, 10.0, 0.1))  # the level follows the key light
    assert not dimmer.shadow[1, 0] and not dimmer.attached[1, 2]
    with pytest.raises(ValueError, match="shadow_irradiance"):
        LightingLevels(shadow_irradiance=1.5)


def test_a_missing_parts_pixels_are_well_lit_where_the_part_itself_would_be():
    """The mask of a missing part marks where the part would be seen; its pixels count as well lit where what
    the camera sees there or the part's own surface (drawn as a ghost) is well lit."""
    from pico_lab.active.env import EnvContext
    from pico_lab.sim.dataset import SimDatasetConfig
    from pico_lab.sim.ik import IKError
    from pico_lab.sim.well_lit import _ghost_rgb, irradiance_render, measure_view
    from plugins.envs.sim_arm import SimArmEnv

    sim = SimDatasetConfig(categories=("Car",), image_size=96, shadow_size=256, cell={"offsamples": 0}).to_dict()
    env = SimArmEnv(rigs=["I04"], defect_type_shares={"missing": 1.0})
    env.setup(EnvContext(data={"sim": sim}))
    try:
        station = env._station("Car")
        env._object, defect = env._make_object(station, "Car", "NG", 0, 0, "missing")
        assert defect.kind == "missing"
        env._set_lights(station.cell, "I04")
        levels, rescued = LightingLevels(), 0
        for pose in env.candidates():
            try:
                station.cell.set_arm_qpos(env._solve(station, pose))
            except (IKError, ValueError):
                continue
            mask, _ = env._masks(station)
            if not mask.any():
                continue
            renderer = station.renderer
            key = key_irradiance(station.cell.model)
            _, plain = measure_view(renderer, levels)
            _, judged = measure_view(renderer, levels, ghost_mask=mask)
            ghost = classify(_ghost_rgb(renderer), irradiance_render(renderer, False, True),
                             irradiance_render(renderer, True, True), key, levels)
            assert np.array_equal(judged.well_lit, plain.well_lit | (mask & ghost.well_lit))
            rescued += int((judged.well_lit & ~plain.well_lit).sum())
        assert rescued > 0  # somewhere the part would be lit while what is seen in its place is not
    finally:
        env.close()
