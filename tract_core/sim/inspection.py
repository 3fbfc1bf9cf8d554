"""What an inspection sees: marker left on the board, measured in the overhead policy view.

The scripted expert decides whether to re-wipe from this measurement alone, so the decision is a
function of pixels a policy also receives (Benchmark v2, docs/task.md "Rework evidence"). The
overhead camera looks straight down at the board centre, so a board-top point (x, y) projects to
pixel column ``(x - x_c) / m + (S - 1) / 2`` and row ``(y_c - y) / m + (S - 1) / 2`` with m the
ground size of one pixel, 2 (board_half + margin) / S.

Ink per pixel is the luminance drop below the clean board, as a fraction of the drop a fully inked
pixel shows: f = clip((L_clean - L) / (L_clean - L_ink), 0, 1). L_clean is the median board
luminance of the view, which is mostly clean at any inspection; L_ink = L_clean lum(INK) / lum(CLEAN)
(the renderer's lighting scales both colours alike). Visible ink is Σ f times the pixel area.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tract_core.sim.dirt import CLEAN_RGB, INK_RGB
from tract_core.sim.scene import SceneConfig

_LUMA = np.array([0.299, 0.587, 0.114])
INK_RATIO = float(_LUMA @ INK_RGB) / float(_LUMA @ CLEAN_RGB)


@dataclass(frozen=True)
class InkReading:
    area_cm2: float  # visible ink on the board
    box: np.ndarray | None  # [x_lo, y_lo, x_hi, y_hi] (world, m) of the inked pixels, None if none


def board_pixels(scene: SceneConfig, size: int, inset: float = 0.005) -> tuple[np.ndarray, np.ndarray, float]:
    """(mask of pixels on the board top, (x, y) of every pixel centre [S, S, 2], pixel ground size [m])."""
    m = 2 * (scene.board_half + scene.overhead_margin) / size
    k = np.arange(size) - (size - 1) / 2
    x = scene.board_center[0] + k[None, :] * m
    y = scene.board_center[1] - k[:, None] * m
    xy = np.stack(np.broadcast_arrays(x, y), -1)
    inside = np.all(np.abs(xy - scene.board_center) < scene.board_half - inset, axis=-1)
    return inside, xy, m


def ink_fraction(images: np.ndarray, scene: SceneConfig) -> tuple[np.ndarray, np.ndarray, float]:
    """Ink fraction f of every board pixel of overhead frames [..., S, S, 3]: (f [..., S, S], xy, m)."""
    inside, xy, m = board_pixels(scene, images.shape[-2])
    lum = images.astype(np.float64) @ _LUMA
    clean = np.median(lum[..., inside], axis=-1)[..., None, None]
    frac = np.clip((clean - lum) / (clean * (1.0 - INK_RATIO)), 0.0, 1.0) * inside
    return frac, xy, m


def visible_ink_cm2(images: np.ndarray, scene: SceneConfig) -> np.ndarray:
    """Visible ink [cm²] of each overhead frame [..., S, S, 3] -> [...]."""
    frac, _, m = ink_fraction(images, scene)
    return frac.sum((-2, -1)) * m * m * 1e4


def read_ink(image: np.ndarray, scene: SceneConfig, min_fraction: float = 0.25) -> InkReading:
    """Visible ink in an overhead frame; ``box`` spans the pixels with ink fraction ≥ ``min_fraction``."""
    frac, xy, m = ink_fraction(image, scene)
    area = float(frac.sum()) * m * m * 1e4
    inked = frac >= min_fraction
    if not inked.any():
        return InkReading(area, None)
    pts = xy[inked]
    return InkReading(area, np.r_[pts.min(0) - m / 2, pts.max(0) + m / 2])
