"""Scene geometry the reviewer judges positions against, derived from the one SceneConfig."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tract_core.sim.scene import SceneConfig


@dataclass(frozen=True)
class Workspace:
    board_center: np.ndarray  # (2,) [m]
    board_half: float  # [m]
    board_top: float  # z of the board surface [m]

    @classmethod
    def from_scene(cls, scene: SceneConfig | None = None) -> Workspace:
        s = scene or SceneConfig()
        return cls(np.array(s.board_center, dtype=float), float(s.board_half), float(s.board_thickness))

    def over_board(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """bool[...]: the point(s) lie over the board, widened by ``margin`` on every side."""
        d = np.abs(np.asarray(xy, dtype=float)[..., :2] - self.board_center)
        return np.all(d <= self.board_half + margin, axis=-1)

    def distance_to_board(self, xy: np.ndarray) -> np.ndarray:
        """Horizontal distance from the point(s) to the board centre [m]."""
        return np.linalg.norm(np.asarray(xy, dtype=float)[..., :2] - self.board_center, axis=-1)
