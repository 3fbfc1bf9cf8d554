"""Synthetic episodes with known content, for checks that need exact expected values."""

from __future__ import annotations

import numpy as np

from tract_core.data.episode import Episode
from tract_core.world import CAMERAS


def synthetic_episode(
    phase_lengths: list[tuple[int, int]], fps: float = 30.0, image_size: int = 16, seed: int = 0
) -> Episode:
    """An episode whose frame i is recognisable everywhere.

    ``phase_lengths`` lists (phase, frames) runs. Image pixel (0, 0) holds (i % 256, i // 256, v),
    state[:, 0] is the time i / fps, the attractor moves linearly in time (x = 0.1 t) and rotates
    about z at 0.2 rad/s, and the gripper closes while the phase is 1..4. The overhead view is a
    clean board with a dark marker square whose area is the dirt left (``dirt_left``), so an
    inspection before a re-wipe shows ink and the last one does not, as in the benchmark.
    """
    phase = np.concatenate([np.full(n, p, dtype=np.int64) for p, n in phase_lengths])
    T = len(phase)
    i = np.arange(T)
    t = i / fps
    rng = np.random.default_rng(seed)
    images = {}
    for v, name in enumerate(CAMERAS):
        im = rng.integers(0, 256, (T, image_size, image_size, 3), dtype=np.uint8)
        if name == "overhead":
            im = 200 + rng.integers(0, 8, im.shape, dtype=np.uint8)
            side = np.round(image_size * 0.4 * np.sqrt(dirt_left(phase))).astype(int)
            for f, n in enumerate(side):
                im[f, 2 : 2 + n, 2 : 2 + n] = 40
        im[:, 0, 0] = np.stack([i % 256, i // 256, np.full(T, v)], axis=1)
        images[name] = im
    state = rng.normal(size=(T, 13)).astype(np.float32)
    state[:, 0] = t
    action = np.zeros((T, 7), dtype=np.float32)
    action[:, 0] = 0.4 + 0.1 * t
    action[:, 1] = 0.05 * np.sin(t)
    action[:, 2] = 0.3
    action[:, 5] = 0.2 * t
    action[:, 6] = ((phase >= 1) & (phase <= 4)).astype(np.float32)
    return Episode(images=images, state=state, action=action, phase=phase, meta={"seed": seed})


def dirt_left(phase: np.ndarray) -> np.ndarray:
    """Fraction of the marker left at each tick: 1 until the first P3, falling linearly over each
    P3 run to 0.3 after one that a re-wipe follows and to 0 after the last one."""
    starts = np.flatnonzero(np.r_[True, phase[1:] != phase[:-1]])
    ends = np.r_[starts[1:], len(phase)]
    wipes = [(a, b) for a, b in zip(starts, ends, strict=True) if phase[a] == 3]
    left, level = np.ones(len(phase)), 1.0
    for k, (a, b) in enumerate(wipes):
        after = 0.3 if k + 1 < len(wipes) else 0.0
        left[a:b] = np.linspace(level, after, b - a)
        left[b:] = level = after
    return left


def wiping_phases(scale: int = 1, rework: bool = False) -> list[tuple[int, int]]:
    """A legal P0..P5 chain (with one P4→P2 rework when asked), each run ``scale`` x its base length."""
    runs = [(0, 20), (1, 15), (2, 15), (3, 40), (4, 10)]
    if rework:
        runs += [(2, 10), (3, 20), (4, 10)]
    return [(p, n * scale) for p, n in [*runs, (5, 20)]]
