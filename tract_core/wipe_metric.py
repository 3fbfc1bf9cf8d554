"""Wipe completion, as the paper's Experiments define it: (S - E) / S x 100 %.

S and E are the marker areas (pixel counts) of aligned start and end top-down board images. The
marker area is found by local black-hat enhancement followed by Otsu thresholding:

1. Crop the central board region: the middle ``crop`` fraction of each image side (default 0.8,
   i.e. a 10 % margin on every side), so board edges, the holder and the table never count.
2. Convert to grey, blur lightly (sigma = 0.1 x marker width, against sensor noise) and take the
   morphological black-hat B = close(I) - I with an elliptical kernel of ``kernel_factor`` x the
   marker width (default 3 x 0.035 x image width: 27 px on the sim's 256 px board image). Closing
   fills every dark structure narrower than the kernel, so B is large on marker strokes and ~0 on
   the light board, whatever the smooth illumination underneath (a local, not global, contrast).
   Marks wider than the kernel count only along their rim: the kernel must exceed the widest mark
   (the sim draws strokes of 4-9 texels and blobs up to 24 texels across, of 256).
3. Threshold B with Otsu. The threshold comes from the *start* image (where markers and board
   make B bimodal) and is applied to both images; Otsu on a clean end image would split pure
   noise into two classes. The threshold never drops below ``min_contrast`` grey levels, so
   sensor noise alone is not marker.

The sim's board camera is fixed, so its start and end images are aligned by construction.
S == 0 (no marker in the start image) leaves the metric undefined: :func:`wipe_completion`
raises ``ValueError`` rather than inventing a score. E > S (the end image shows more dark marks
than the start, e.g. an occluded or smeared board) gives a negative completion, reported as is.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class WipeMetricConfig:
    marker_width_frac: float = 0.035  # widest marker stroke / image width (the sim: 9 of 256 texels)
    kernel_factor: float = 3.0  # black-hat kernel side = kernel_factor x marker width
    blur_frac: float = 0.1  # Gaussian pre-blur sigma / marker width (against sensor noise)
    crop: float = 0.8  # central fraction of each side that counts as board
    min_contrast: float = 25.0  # grey levels; floor under the Otsu threshold


def kernel_size(width: int, cfg: WipeMetricConfig = WipeMetricConfig()) -> int:
    """Odd black-hat kernel side in pixels for an image ``width`` pixels wide (at least 3)."""
    k = round(cfg.kernel_factor * cfg.marker_width_frac * width)
    return max(3, k | 1)


def blackhat_response(img: np.ndarray, cfg: WipeMetricConfig = WipeMetricConfig()) -> np.ndarray:
    """close(I) - I on the grey central crop of ``img`` (uint8[H, W] or uint8[H, W, 3])."""
    grey = img if img.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
    h, w = grey.shape
    mh, mw = round(h * (1 - cfg.crop) / 2), round(w * (1 - cfg.crop) / 2)
    board = grey[mh : h - mh, mw : w - mw]
    sigma = cfg.blur_frac * cfg.marker_width_frac * w
    if sigma > 0.3:  # below ~0.3 px the Gaussian is a no-op
        board = cv2.GaussianBlur(board, (0, 0), sigma)
    k = kernel_size(w, cfg)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    return cv2.morphologyEx(board, cv2.MORPH_BLACKHAT, kernel, borderType=cv2.BORDER_REPLICATE)


def marker_threshold(img: np.ndarray, cfg: WipeMetricConfig = WipeMetricConfig()) -> float:
    """max(Otsu threshold of the black-hat response, ``min_contrast``)."""
    otsu, _ = cv2.threshold(blackhat_response(img, cfg), 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    return max(float(otsu), cfg.min_contrast)


def marker_mask(
    img: np.ndarray, threshold: float | None = None, cfg: WipeMetricConfig = WipeMetricConfig()
) -> np.ndarray:
    """Boolean marker mask of the central crop; ``threshold`` defaults to this image's own."""
    t = marker_threshold(img, cfg) if threshold is None else threshold
    return blackhat_response(img, cfg) > t


def marker_area(
    img: np.ndarray, threshold: float | None = None, cfg: WipeMetricConfig = WipeMetricConfig()
) -> int:
    """Marker pixel count in the central crop of ``img``."""
    return int(np.count_nonzero(marker_mask(img, threshold, cfg)))


def wipe_completion(
    start_img: np.ndarray, end_img: np.ndarray, cfg: WipeMetricConfig = WipeMetricConfig()
) -> float:
    """(S - E) / S x 100 with one threshold, Otsu's on the start image, for both areas."""
    if start_img.shape != end_img.shape:
        raise ValueError(f"start and end images differ in shape: {start_img.shape} vs {end_img.shape}")
    t = marker_threshold(start_img, cfg)
    S = marker_area(start_img, t, cfg)
    if S == 0:
        raise ValueError("the start image shows no marker (S = 0): wipe completion is undefined")
    E = marker_area(end_img, t, cfg)
    return 100.0 * (S - E) / S
