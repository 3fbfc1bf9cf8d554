"""Wipe completion on synthetic boards with known marker pixels (and on the sim board camera)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tract_core.wipe_metric import WipeMetricConfig, kernel_size, marker_area, marker_mask, wipe_completion

W = 256
CFG = WipeMetricConfig()
MARGIN = round(W * (1 - CFG.crop) / 2)


def _strokes(rng: np.random.Generator, n: int = 6) -> np.ndarray:
    """Ground-truth marker mask like the sim's: polylines 4-9 px wide and up to two filled blobs."""
    mask = np.zeros((W, W), np.uint8)
    for _ in range(n):
        pts = rng.integers(MARGIN + 8, W - MARGIN - 8, size=(4, 2)).astype(np.int32)
        cv2.polylines(mask, [pts], False, 1, thickness=int(rng.integers(4, 10)), lineType=cv2.LINE_8)
    for _ in range(2):
        ctr = tuple(int(v) for v in rng.integers(MARGIN + 20, W - MARGIN - 20, 2))
        cv2.ellipse(mask, ctr, (int(rng.integers(4, 12)), int(rng.integers(4, 12))), 30.0, 0, 360, 1, -1)
    return mask.astype(bool)


def _render(mask: np.ndarray, rng: np.random.Generator, noise: float, shade: bool) -> np.ndarray:
    """Light board (210) with dark marker (40), optional illumination ramp and sensor noise, RGB."""
    img = np.where(mask, 40.0, 210.0)
    if shade:
        yy, xx = np.mgrid[0:W, 0:W] / W
        img *= 0.55 + 0.45 * (0.6 * xx + 0.4 * (1 - yy))  # lit from one corner: 0.55 .. 1.0
    img = img + rng.normal(0.0, noise, img.shape)
    grey = np.clip(img, 0, 255).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)


def _crop(mask: np.ndarray) -> np.ndarray:
    return mask[MARGIN : W - MARGIN, MARGIN : W - MARGIN]


def _erase(mask: np.ndarray, fraction: float) -> np.ndarray:
    """Remove the leftmost marker columns holding ``fraction`` of the marker pixels."""
    cum = np.cumsum(mask.sum(axis=0)) / mask.sum()
    cut = int(np.searchsorted(cum, fraction))
    out = mask.copy()
    out[:, : cut + 1] = False
    return out


def test_kernel_is_odd_and_wider_than_the_widest_mark() -> None:
    k = kernel_size(W)
    assert k % 2 == 1 and k > 24  # the sim's widest blob, 24 px across at 256 px
    assert kernel_size(16) == 3


@pytest.mark.parametrize(("noise", "shade"), [(0.0, False), (4.0, False), (4.0, True), (8.0, True)])
def test_mask_matches_drawn_strokes(noise: float, shade: bool) -> None:
    rng = np.random.default_rng(0)
    truth = _crop(_strokes(rng))
    found = marker_mask(_render(_strokes(np.random.default_rng(0)), rng, noise, shade))
    iou = (found & truth).sum() / (found | truth).sum()
    assert iou > 0.85, iou


@pytest.mark.parametrize("fraction", [0.0, 0.25, 0.5, 0.9, 1.0])
@pytest.mark.parametrize(("noise", "shade"), [(0.0, False), (5.0, True)])
def test_completion_matches_erased_fraction(fraction: float, noise: float, shade: bool) -> None:
    rng = np.random.default_rng(1)
    start = _strokes(rng)
    end = _erase(start, fraction) if fraction < 1.0 else np.zeros_like(start)
    S, E = _crop(start).sum(), _crop(end).sum()
    expected = 100.0 * (S - E) / S
    got = wipe_completion(_render(start, rng, noise, shade), _render(end, rng, noise, shade))
    assert got == pytest.approx(expected, abs=3.0)


def test_clean_board_has_no_marker_even_under_shading() -> None:
    rng = np.random.default_rng(2)
    clean = _render(np.zeros((W, W), bool), rng, noise=6.0, shade=True)
    assert marker_area(clean) < 0.002 * (W - 2 * MARGIN) ** 2


def test_marks_outside_the_central_crop_do_not_count() -> None:
    rng = np.random.default_rng(3)
    mask = np.zeros((W, W), bool)
    mask[2 : MARGIN - 2, 20:200] = True  # a dark band on the board's edge
    assert marker_area(_render(mask, rng, noise=2.0, shade=False)) == 0


def test_empty_start_is_undefined() -> None:
    rng = np.random.default_rng(4)
    clean = _render(np.zeros((W, W), bool), rng, noise=2.0, shade=False)
    with pytest.raises(ValueError, match="S = 0"):
        wipe_completion(clean, clean)


def test_misaligned_shapes_are_refused() -> None:
    with pytest.raises(ValueError, match="shape"):
        wipe_completion(np.zeros((64, 64, 3), np.uint8), np.zeros((32, 32, 3), np.uint8))


@pytest.mark.parametrize("seed", [3, 11])
def test_sim_board_camera_matches_wiped_texels(seed: int) -> None:
    """Clear a known share of the sim's dirt texels; the board camera's score must match it."""
    from tract_core.sim.dirt import CLEAN_RGB
    from tract_core.sim.env import EnvConfig, WipeEnv

    env = WipeEnv(EnvConfig())
    try:
        env.reset(seed=seed)
        start = env.render_board()
        dirt = env.dirt
        initial = int(dirt.mask.sum())
        cut = int(np.median(np.nonzero(dirt.mask.any(axis=0))[0]))  # wipe the left part of the marks
        dirt.mask[:, :cut] = False
        dirt.texture[:, :cut] = CLEAN_RGB
        dirt.version += 1  # as DirtLayer.wipe does, so the board texture is re-uploaded
        end = env.render_board()
        removed = 100.0 * (initial - int(dirt.mask.sum())) / initial
    finally:
        env.close()
    assert 20.0 < removed < 80.0
    assert wipe_completion(start, end) == pytest.approx(removed, abs=2.0)
    assert wipe_completion(start, start) == 0.0
