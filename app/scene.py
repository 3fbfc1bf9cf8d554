"""The MuJoCo world in viser: full visual meshes, live body poses, dirt texture, frames, correction.

viser has no MJCF loader, so the scene is built from ``model.geom_*`` / ``model.mesh_*``: one frame
per body carrying its geoms as children, so a tick moves only the bodies that move (one
``server.atomic()`` batch). The browser renders the full Panda visual meshes (geom groups of
:data:`~tract_core.sim.scene.DASHBOARD_GEOMGROUP`); the policy cameras never see them. A textured
box (the board) carries its texture as an image on its top face, resent when the texture changed,
at most ``texture_hz`` times a second. The attractor frame, the actual TCP frame and the
integrator's correction (the translation of Exp(Δξ) in Eq. 12, from T^TE to T^cmd) are drawn over
the robot.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import trimesh
import viser

from app.throttle import Throttle
from tract_core.sim.scene import DASHBOARD_GEOMGROUP
from tract_core.telemetry import TickRecord

G = mujoco.mjtGeom
_IMAGE_FACE_UP = (0.0, 1.0, 0.0, 0.0)  # viser images face -z with rows along -y; flip to face +z, rows +y
_DEFAULT_RGBA = (0.5, 0.5, 0.5, 1.0)  # MuJoCo's default geom rgba: a material colour wins over it


@dataclass(frozen=True)
class SceneViewConfig:
    groups: tuple[int, ...] = DASHBOARD_GEOMGROUP  # geom group g is drawn when groups[g] is truthy
    arrow_gain: float = 5.0  # the correction arrow is drawn this many times its true length
    plane_half: float = 2.0  # [m] drawn size of an infinite plane
    # a texture change (the board while it is wiped) is resent at most this often: each resend is a
    # PNG encode on the server and a decode plus texture upload in every tab (docs/dashboard.md)
    texture_hz: float = 5.0
    root: str = "/world"


class SceneView:
    """Builds the scene once per model and moves it from ``data.xpos`` / ``data.xquat``."""

    def __init__(self, server: viser.ViserServer, config: SceneViewConfig | None = None) -> None:
        self.server = server
        self.config = config or SceneViewConfig()
        self.model: mujoco.MjModel | None = None
        self._frames: list[viser.FrameHandle] = []
        self._dynamic: np.ndarray = np.zeros(0, dtype=int)
        self._dynamic_frames: list[viser.FrameHandle] = []
        self._textures: list[tuple[viser.ImageHandle, np.ndarray]] = []
        self._texture_version: int | None = None
        self._texture_due = Throttle(self.config.texture_hz)
        scene = server.scene
        self._ee = scene.add_frame("/tcp", axes_length=0.07, axes_radius=0.004, origin_radius=0.008)
        self._attractor = scene.add_frame(
            "/attractor", axes_length=0.11, axes_radius=0.002, origin_color=(255, 0, 255)
        )
        self._arrow = scene.add_arrows(
            "/correction",
            np.zeros((1, 2, 3), dtype=np.float32),
            (255, 0, 200),
            shaft_radius=0.003,
            head_radius=0.008,
            head_length=0.015,
            visible=False,
        )

    def build(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """(Re)create every visible geom for ``model`` at the poses in ``data``."""
        for frame in self._frames:
            frame.remove()
        self.model, self._frames, self._textures = model, [], []
        self._texture_version = None
        root, groups = self.config.root, self.config.groups
        by_body: dict[int, list[int]] = {}
        for g in range(model.ngeom):
            grp = int(model.geom_group[g])
            if grp < len(groups) and groups[grp] and model.geom_rgba[g, 3] > 0:
                by_body.setdefault(int(model.geom_bodyid[g]), []).append(g)
        dynamic = []
        with self.server.atomic():
            for b, geoms in by_body.items():
                name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}"
                frame = self.server.scene.add_frame(
                    f"{root}/{name}", show_axes=False, position=data.xpos[b], wxyz=data.xquat[b]
                )
                self._frames.append(frame)
                if model.body_weldid[b] != 0:
                    dynamic.append((b, frame))
                for g in geoms:
                    self._add_geom(f"{root}/{name}", model, g)
        self._dynamic = np.array([b for b, _ in dynamic], dtype=int)
        self._dynamic_frames = [f for _, f in dynamic]

    def _add_geom(self, parent: str, model: mujoco.MjModel, g: int) -> None:
        mesh = _geom_mesh(model, g, self.config.plane_half)
        if mesh is None:
            return
        name = f"{parent}/{mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f'geom{g}'}"
        rgba = _geom_rgba(model, g)
        self.server.scene.add_mesh_simple(
            name,
            mesh.vertices.astype(np.float32),
            mesh.faces.astype(np.uint32),
            color=tuple(int(255 * c) for c in rgba[:3]),
            opacity=float(rgba[3]) if rgba[3] < 1 else None,
            position=model.geom_pos[g],
            wxyz=model.geom_quat[g],
        )
        texture = _rgb_texture(model, g)
        if texture is not None and model.geom_type[g] == G.mjGEOM_BOX:
            hx, hy, hz = model.geom_size[g]
            handle = self.server.scene.add_image(
                f"{name}/texture",
                texture,
                2 * hx,
                2 * hy,
                format="png",
                position=(0.0, 0.0, hz + 1e-4),  # just above the top face, in the geom frame
                wxyz=_IMAGE_FACE_UP,
            )
            self._textures.append((handle, texture))

    def update(
        self, data: mujoco.MjData, rec: TickRecord | None, texture_version: int | None, flush: bool = False
    ) -> None:
        """Move the bodies and frames; resend textures when ``texture_version`` changed, at most
        ``texture_hz`` times a second unless ``flush`` (a run's first and last view)."""
        with self.server.atomic():
            pos, quat = data.xpos[self._dynamic], data.xquat[self._dynamic]
            for i, frame in enumerate(self._dynamic_frames):
                frame.position = pos[i]
                frame.wxyz = quat[i]
            if texture_version != self._texture_version and self._texture_due.due(flush):
                for handle, texture in self._textures:
                    handle.image = texture
                self._texture_version = texture_version
            if rec is not None:
                self._overlays(rec)

    def _overlays(self, rec: TickRecord) -> None:
        if rec.ee_pose is not None:
            self._ee.position, self._ee.wxyz = rec.ee_pose[:3], rec.ee_pose[3:7]
        if rec.attractor_pose is not None:
            self._attractor.position, self._attractor.wxyz = rec.attractor_pose[:3], rec.attractor_pose[3:7]
        show = rec.correction is not None and rec.policy_action is not None and rec.command is not None
        if show:
            start = np.asarray(rec.policy_action[:3], dtype=np.float32)
            end = start + self.config.arrow_gain * (np.asarray(rec.command[:3]) - start)
            self._arrow.points = np.stack([start, end]).astype(np.float32)[None]
        if self._arrow.visible != show:
            self._arrow.visible = show


def _geom_mesh(model: mujoco.MjModel, g: int, plane_half: float) -> trimesh.Trimesh | None:
    """Triangles of geom ``g`` in its own frame (None for types the dashboard does not draw)."""
    t, size = model.geom_type[g], model.geom_size[g]
    if t == G.mjGEOM_MESH:
        m = model.geom_dataid[g]
        va, nv = model.mesh_vertadr[m], model.mesh_vertnum[m]
        fa, nf = model.mesh_faceadr[m], model.mesh_facenum[m]
        return trimesh.Trimesh(model.mesh_vert[va : va + nv], model.mesh_face[fa : fa + nf], process=False)
    if t == G.mjGEOM_BOX:
        return trimesh.creation.box(extents=2 * size)
    if t == G.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    if t == G.mjGEOM_ELLIPSOID:
        sphere = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        sphere.apply_scale(size)
        return sphere
    if t == G.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=(12, 12))
    if t == G.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=24)
    if t == G.mjGEOM_PLANE:
        hx, hy = (s if s > 0 else plane_half for s in size[:2])
        return trimesh.creation.box(extents=(2 * hx, 2 * hy, 1e-3))
    return None


def _geom_rgba(model: mujoco.MjModel, g: int) -> np.ndarray:
    mat = model.geom_matid[g]
    if mat >= 0 and np.allclose(model.geom_rgba[g], _DEFAULT_RGBA):
        return model.mat_rgba[mat]
    return model.geom_rgba[g]


def _rgb_texture(model: mujoco.MjModel, g: int) -> np.ndarray | None:
    """A (H, W, 3) view of the 2-D RGB texture on geom ``g``'s material, if it has one."""
    mat = model.geom_matid[g]
    if mat < 0:
        return None
    tex = model.mat_texid[mat, mujoco.mjtTextureRole.mjTEXROLE_RGB]
    if tex < 0 or model.tex_type[tex] != mujoco.mjtTexture.mjTEXTURE_2D or model.tex_nchannel[tex] != 3:
        return None
    h, w, adr = model.tex_height[tex], model.tex_width[tex], model.tex_adr[tex]
    return model.tex_data[adr : adr + h * w * 3].reshape(h, w, 3)
