"""Offscreen rendering of the inspection camera: RGB images and defect masks.

Masks are MuJoCo segmentation renders (every pixel holds the id of the geom it shows), so a
defect pixel is a pixel where a defect geom is the *visible* surface: occlusion by the object
itself, the gripper or the stud is exact. The missing-part defect is drawn as a "ghost" (geom
group 4) in the mask pass only: the mask marks where the removed part would be seen.

The OpenGL back end is picked when the renderer is made (``egl`` by default; ``osmesa`` also works
on CPU), never at import time.
"""

from __future__ import annotations

import importlib
import os

import mujoco
import numpy as np

from pico_lab.sim.cell import GROUP_FIXTURE, GROUP_GHOST, GROUP_OBJECT, GROUP_ROBOT, InspectionCell

BACKENDS = ("egl", "osmesa", "glfw")


def make_gl_context(backend: str = "egl", width: int = 256, height: int = 256):
    """An offscreen OpenGL context (``mujoco.egl`` / ``mujoco.osmesa`` / ``mujoco.glfw``) to share between renderers."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown OpenGL back end {backend!r}; use one of {BACKENDS}")
    env = os.environ.get("MUJOCO_GL")
    if env and env.lower() != backend:
        raise RuntimeError(f"MUJOCO_GL={env} is set but the cell renderer was asked for {backend!r}; make them agree")
    try:
        module = importlib.import_module(f"mujoco.{backend}")
        return module.GLContext(width, height)
    except Exception as err:  # noqa: BLE001 - GL set-up fails in many library-specific ways
        raise RuntimeError(
            f"cannot create a {backend} OpenGL context for MuJoCo ({type(err).__name__}: {err}); on a headless "
            "Linux machine install libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 (egl) or libosmesa6 (osmesa)"
        ) from err


class CellRenderer:
    """Renders ``cell``'s inspection camera at ``cell.cfg.image_size`` squared."""

    def __init__(self, cell: InspectionCell, backend: str = "egl", gl_context=None) -> None:
        """``gl_context``: share one OpenGL context between renderers (close each renderer before the next)."""
        self.cell = cell
        size = cell.cfg.image_size
        self.size = size
        self._owns_gl = gl_context is None
        self._gl = make_gl_context(backend, size, size) if gl_context is None else gl_context
        self._gl.make_current()
        self._con = mujoco.MjrContext(cell.model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scene = mujoco.MjvScene(cell.model, maxgeom=2000)
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = cell.index.camera
        self._rect = mujoco.MjrRect(0, 0, size, size)
        self._rgb_option = self._option((GROUP_OBJECT, GROUP_FIXTURE, GROUP_ROBOT))
        self._mask_option = self._option((GROUP_OBJECT, GROUP_FIXTURE, GROUP_ROBOT, GROUP_GHOST))
        self._rgb = np.empty((size, size, 3), np.uint8)

    @staticmethod
    def _option(groups: tuple[int, ...]) -> mujoco.MjvOption:
        option = mujoco.MjvOption()
        option.geomgroup[:] = 0
        option.geomgroup[list(groups)] = 1
        option.sitegroup[:] = 0
        option.flags[mujoco.mjtVisFlag.mjVIS_LIGHT] = 0
        return option

    def upload_textures(self) -> None:
        """Send the object's texture (changed by :meth:`InspectionCell.apply_object`) to the GPU."""
        self._gl.make_current()
        mujoco.mjr_uploadTexture(self.cell.model, self._con, self.cell.index.body_texture)

    def _draw(self, option: mujoco.MjvOption, segment: bool) -> np.ndarray:
        self._gl.make_current()
        mujoco.mjv_updateScene(
            self.cell.model, self.cell.data, option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = segment
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = segment
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = not segment
        mujoco.mjr_render(self._rect, self._scene, self._con)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._con)
        return np.flipud(self._rgb)

    def rgb(self) -> np.ndarray:
        """The camera image under the active rig, ``(H, W, 3)`` uint8."""
        return self._draw(self._rgb_option, segment=False).copy()

    def geom_ids(self) -> np.ndarray:
        """Per-pixel geom id of the visible surface (ghost parts included), -1 for none."""
        image = self._draw(self._mask_option, segment=True).astype(np.int64)
        segid = image[..., 0] + image[..., 1] * 256 + image[..., 2] * 65536  # 0 = background
        lookup = np.full(self._scene.ngeom + 1, -1, np.int64)
        for i in range(self._scene.ngeom):
            geom = self._scene.geoms[i]
            if geom.segid >= 0 and geom.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                lookup[geom.segid + 1] = geom.objid
        if segid.max() > self._scene.ngeom:
            raise RuntimeError("segmentation render returned ids beyond the scene; multisampling mixed the ids")
        return lookup[segid]

    def defect_mask(self) -> np.ndarray:
        """Boolean mask of the pixels where a defect geom or a ghost part is the visible surface."""
        ids = self.geom_ids()
        m = self.cell.model
        defect = np.zeros(m.ngeom + 1, bool)
        defect[self.cell.defect_geoms] = True
        ghosts = [g for g in self.cell.index.part_geoms if m.geom_group[g] == GROUP_GHOST]
        defect[ghosts] = True
        return defect[ids]  # id -1 indexes the extra False entry

    @property
    def gl_context(self):
        return self._gl

    def close(self) -> None:
        """Free the MuJoCo render context (with its own GL context current), then an owned GL context."""
        if getattr(self, "_con", None) is not None:
            self._gl.make_current()
            self._con.free()
            self._con = None
        if getattr(self, "_gl", None) is not None and self._owns_gl:
            self._gl.free()
        self._gl = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown: GL may already be gone
            pass

    def __enter__(self) -> CellRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
