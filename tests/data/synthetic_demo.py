"""Deterministic synthetic episodes for the dataset tests (also imported by the kill -9 writer)."""

from __future__ import annotations

import cv2
import numpy as np

from tract_core.data.episode import Episode
from tract_core.world import BENCHMARK, SCENES

PHASES = (0, 1, 2, 3, 4, 2, 3, 4, 5)  # one re-wipe (P4 -> P2)
VIDEO_MAE = 3.0  # grey levels of decoded frames; measured ~0.7-1.2 for VP9 yuv444p CRF 20 at 64x64


def frames(rng: np.random.Generator, T: int, size: int) -> np.ndarray:
    """Rendered-looking views: a shaded table, a board and a moving coloured tool."""
    out = np.empty((T, size, size, 3), np.uint8)
    base = np.full((size, size, 3), rng.integers(120, 200, 3), np.uint8)
    cv2.rectangle(base, (size // 8, size // 2), (7 * size // 8, 7 * size // 8), (235, 235, 230), -1)
    cx, cy = rng.uniform(0.2, 0.8, 2) * size
    for t in range(T):
        f = base.copy()
        x = int(cx + 0.25 * size * np.sin(t / 9.0))
        y = int(cy + 0.15 * size * np.cos(t / 13.0))
        cv2.circle(f, (x, y), max(2, size // 10), (200, 40, 30), -1)
        cv2.line(f, (x, y), (size // 2, 0), (60, 60, 60), max(1, size // 32))
        out[t] = cv2.GaussianBlur(f, (3, 3), 0)
    return out


def make_episode(
    seed: int,
    T: int = 45,
    size: int = 64,
    source: str = "scripted",
    task: str = "wipe the marker off the board",
) -> Episode:
    rng = np.random.default_rng(seed)
    phase = np.array(PHASES, dtype=np.int64)[np.arange(T) * len(PHASES) // T]  # every phase, T >= 9
    return Episode(
        images={"external": frames(rng, T, size), "wrist": frames(rng, T, size)},
        state=rng.normal(size=(T, 13)).astype(np.float32),
        action=rng.normal(size=(T, 7)).astype(np.float32),
        phase=phase,
        task=task,
        meta={
            "seed": seed,
            "friction": {
                "condition": "perturbed",
                "board_mu": float(rng.uniform(0.4, 1.2)),
                "patches": [[0.1, 0.2]],
            },
            "source": source,
            "benchmark": BENCHMARK,
            "scene": SCENES[seed % 2],
            "success": bool(seed % 2 == 0),
            "wipe_completion": float(90 + seed % 10),
        },
    )
