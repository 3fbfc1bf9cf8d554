"""Wipeable marker layer: a mask of dirty texels painted into the board texture.

Texel (r, c) covers the board-top point x = x₀ + (c + ½)s, y = y₁ − (r + ½)s, with s the texel
pitch (row 0 is the far, +y edge, as in the top-down board camera's image). A texel is wiped when
the pad presses with total normal force ≥ ``min_force`` and the point lies inside the pad's bottom
face footprint, with the face within ``contact_tol`` of the board top there (a tilted pad only
wipes where it touches).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import mujoco
import numpy as np

from tract_core.sim.scene import SceneConfig, SceneIds

CLEAN_RGB = (245, 245, 240)
INK_RGB = (20, 30, 90)  # dark-blue whiteboard marker


@dataclass(frozen=True)
class DirtConfig:
    region_half: float = 0.10  # marker drawn within +-10 cm of the board centre
    n_strokes: tuple[int, int] = (3, 6)  # inclusive
    stroke_width: tuple[int, int] = (4, 9)  # [texels]
    n_blobs: tuple[int, int] = (0, 2)
    min_force: float = 3.0  # [N]
    contact_tol: float = 0.002  # [m]


class DirtLayer:
    """Owns the dirt mask and keeps the texture in ``model.tex_data`` in sync with it."""

    def __init__(
        self, model: mujoco.MjModel, ids: SceneIds, scene: SceneConfig, config: DirtConfig | None = None
    ) -> None:
        self.config = config or DirtConfig()
        self.ids = ids
        t = ids.dirt_tex
        h, w = int(model.tex_height[t]), int(model.tex_width[t])
        if model.tex_nchannel[t] != 3:
            raise ValueError("dirt texture must be RGB")
        adr = int(model.tex_adr[t])
        self.texture = model.tex_data[adr : adr + h * w * 3].reshape(h, w, 3)  # a view: edits go to the model
        self.mask = np.zeros((h, w), dtype=bool)
        self.pitch = 2.0 * scene.board_half / w
        self.x0 = scene.board_center[0] - scene.board_half
        self.y1 = scene.board_center[1] + scene.board_half
        self.top = scene.board_thickness
        self.center = np.array(scene.board_center)
        self.pad_half = np.array(scene.pad_half)
        self.initial = 1
        self.version = 0  # bumped on every texture edit, for cheap "re-upload needed" checks

    def reset(self, rng: np.random.Generator) -> None:
        """Draw a seeded marker pattern: smooth random strokes plus a few filled blobs."""
        c = self.config
        h, w = self.mask.shape
        canvas = np.zeros((h, w), dtype=np.uint8)
        lo, hi = self._texel(self.center - c.region_half), self._texel(self.center + c.region_half)
        c_lo, c_hi = sorted((lo[1], hi[1]))
        r_lo, r_hi = sorted((lo[0], hi[0]))
        for _ in range(int(rng.integers(c.n_strokes[0], c.n_strokes[1] + 1))):
            p0 = rng.uniform((c_lo, r_lo), (c_hi, r_hi))
            heading = rng.uniform(0, 2 * np.pi)
            turn = rng.normal(0.0, 0.25, size=8).cumsum()
            step = rng.uniform(6, 12)
            pts = p0 + step * np.stack([np.cos(heading + turn), np.sin(heading + turn)], 1).cumsum(0)
            pts = np.clip(np.vstack([p0, pts]), (c_lo, r_lo), (c_hi, r_hi))
            cv2.polylines(canvas, [pts.astype(np.int32)], False, 1, int(rng.integers(*c.stroke_width)))
        for _ in range(int(rng.integers(c.n_blobs[0], c.n_blobs[1] + 1))):
            ctr = rng.uniform((c_lo, r_lo), (c_hi, r_hi)).astype(int)
            axes = rng.uniform(4, 12, 2).astype(int)
            cv2.ellipse(
                canvas,
                tuple(int(v) for v in ctr),
                tuple(int(v) for v in axes),
                float(rng.uniform(0, 180)),
                0,
                360,
                1,
                -1,
            )
        self.initial = max(int(canvas.sum()), 1)
        self.keep(canvas.astype(bool))

    def keep(self, mask: np.ndarray) -> None:
        """Make ``mask`` the dirt (``initial`` unchanged): erasing residual dirt for visibility tests."""
        self.mask[:] = mask
        self.texture[:] = CLEAN_RGB
        self.texture[self.mask] = INK_RGB
        self.version += 1

    @property
    def remaining(self) -> float:
        """Remaining / initial dirty texels."""
        return float(self.mask.sum()) / self.initial

    def wipe(self, data: mujoco.MjData, normal_force: float) -> bool:
        """Clear the texels under the pressing pad; returns whether any texel changed."""
        if normal_force < self.config.min_force:
            return False
        g = self.ids.pad_geom
        ctr, R = data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3)
        px, py, pz = self.pad_half
        corners = ctr[:2] + (R[:2, :2] @ np.array([[px, px, -px, -px], [py, -py, py, -py]])).T
        lo, hi = corners.min(0), corners.max(0)
        (r0, c0), (r1, c1) = self._texel(np.array([lo[0], hi[1]])), self._texel(np.array([hi[0], lo[1]]))
        h, w = self.mask.shape
        r0, r1, c0, c1 = max(r0, 0), min(r1 + 1, h), max(c0, 0), min(c1 + 1, w)
        if r0 >= r1 or c0 >= c1:
            return False
        xs = self.x0 + (np.arange(c0, c1) + 0.5) * self.pitch
        ys = self.y1 - (np.arange(r0, r1) + 0.5) * self.pitch
        d = np.stack(np.broadcast_arrays(xs[None, :], ys[:, None], self.top), -1) - ctr
        local = d @ R  # board-top points in the pad frame
        under = (
            (np.abs(local[..., 0]) <= px)
            & (np.abs(local[..., 1]) <= py)
            & (local[..., 2] >= -pz - self.config.contact_tol)
        )
        block = self.mask[r0:r1, c0:c1]
        hit = under & block
        if not hit.any():
            return False
        block[hit] = False
        self.texture[r0:r1, c0:c1][hit] = CLEAN_RGB
        self.version += 1
        return True

    def _texel(self, xy: np.ndarray) -> tuple[int, int]:
        """(row, col) of the texel holding a board-top point."""
        return int((self.y1 - xy[1]) / self.pitch), int((xy[0] - self.x0) / self.pitch)

    def texel_centers(self) -> tuple[np.ndarray, np.ndarray]:
        """World x of each column and y of each row."""
        h, w = self.mask.shape
        return self.x0 + (np.arange(w) + 0.5) * self.pitch, self.y1 - (np.arange(h) + 0.5) * self.pitch
