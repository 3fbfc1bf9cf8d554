"""Offscreen MuJoCo rendering of named cameras, sharing one GL context.

Software EGL rendering cost is dominated by triangles, so each camera renders only the geom groups
it is given (see :mod:`tract_core.sim.scene`). The context is owned here so that an edited texture
(the dirt layer) can be re-uploaded into it, which ``mujoco.Renderer`` does not expose. The EGL
backend is selected in :mod:`tract_core.sim` before mujoco is imported.
"""

from __future__ import annotations

import os

import mujoco
import numpy as np


def _gl_context(width: int, height: int) -> mujoco.GLContext:
    """EGL explicitly: ``mujoco.GLContext`` is bound to whatever backend was chosen when mujoco was
    first imported, which is GLFW (needs a display) if that import came before :mod:`tract_core.sim`."""
    if os.environ.get("MUJOCO_GL", "egl") == "egl":
        from mujoco.egl import GLContext

        return GLContext(width, height)
    return mujoco.GLContext(width, height)


class CameraRig:
    """Renders RGB images of fixed or body-mounted model cameras into preallocated buffers."""

    def __init__(self, model: mujoco.MjModel, max_geom: int = 2000) -> None:
        self.model = model
        size = max(model.vis.global_.offwidth, model.vis.global_.offheight)
        self._gl = _gl_context(size, size)
        self._gl.make_current()
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scene = mujoco.MjvScene(model, maxgeom=max_geom)
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._opt: dict[tuple[int, ...], mujoco.MjvOption] = {}
        self._bufs: dict[tuple[int, int], np.ndarray] = {}

    def render(
        self, data: mujoco.MjData, camera: int, size: tuple[int, int], groups: tuple[int, ...]
    ) -> np.ndarray:
        """An (H, W, 3) uint8 image, freshly allocated (the caller keeps it)."""
        h, w = size
        self._gl.make_current()
        self._cam.fixedcamid = camera
        mujoco.mjv_updateScene(
            self.model, data, self._option(groups), None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        viewport = mujoco.MjrRect(0, 0, w, h)
        mujoco.mjr_render(viewport, self._scene, self._con)
        buf = self._bufs.setdefault((h, w), np.empty((h, w, 3), dtype=np.uint8))
        mujoco.mjr_readPixels(buf, None, viewport, self._con)
        return buf[::-1].copy()  # OpenGL rows start at the bottom

    def upload_texture(self, tex_id: int) -> None:
        """Push an edited ``model.tex_data`` texture to the GPU (~1.5 ms, so only when it changed)."""
        self._gl.make_current()
        mujoco.mjr_uploadTexture(self.model, self._con, tex_id)

    def _option(self, groups: tuple[int, ...]) -> mujoco.MjvOption:
        opt = self._opt.get(groups)
        if opt is None:
            opt = mujoco.MjvOption()
            opt.geomgroup[:] = groups
            opt.sitegroup[:] = 0
            self._opt[groups] = opt
        return opt

    def close(self) -> None:
        if self._gl is not None:
            self._gl.make_current()
            self._con.free()
            self._gl.free()
            self._gl = None

    def __del__(self) -> None:
        try:  # noqa: SIM105 (at interpreter shutdown even the contextlib module may be gone)
            self.close()
        except Exception:
            pass
