"""Small phase-structured toy episodes for benchmarks and tests of the models (not a simulator).

Everything a model must learn is observable: each phase has its own image colour, attractor
target and gripper command, and the elapsed fraction of the phase is in the state and the image
brightness, so the boundary k*, the route, the phase and the advance targets are all predictable.
One episode in two takes the registered P4 -> P2 re-wipe edge.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from tract_core.data.episode import Episode
from tract_core.policy.config import PolicyConfig
from tract_core.policy.norm import fit_safety_box
from tract_core.spaces import ACTION_DIM, STATE_DIM
from tract_core.train.stats import compute_stats
from tract_core.train.windows import WindowConfig, WindowDataset
from tract_core.world import CAMERAS

_ORDER = (0, 1, 2, 3, 4, 5)
_REWORK_ORDER = (0, 1, 2, 3, 4, 2, 3, 4, 5)
_GOALS = np.array(
    [
        [0.45, -0.20, 0.30],
        [0.45, -0.20, 0.15],
        [0.55, 0.10, 0.05],
        [0.60, 0.15, 0.005],
        [0.55, 0.10, 0.20],
        [0.40, -0.20, 0.30],
    ]
)
_COLOURS = np.array(
    [[200, 40, 40], [40, 200, 40], [40, 40, 200], [200, 200, 40], [200, 40, 200], [40, 200, 200]]
)


def synthetic_episode(
    seed: int, length: int = 120, image_size: int = 64, cameras: tuple[str, ...] = CAMERAS
) -> Episode:
    rng = np.random.default_rng(seed)
    order = _REWORK_ORDER if seed % 2 else _ORDER
    if length < 3 * len(order):
        raise ValueError(f"length must be at least {3 * len(order)}")
    seg = 3 + rng.multinomial(length - 3 * len(order), rng.dirichlet(np.full(len(order), 4.0)))
    phase = np.repeat(np.array(order), seg)
    progress = np.concatenate([np.arange(n) / (n - 1) for n in seg])
    t = np.arange(length)

    action = np.zeros((length, ACTION_DIM), np.float32)
    action[:, :3] = _GOALS[phase] + 0.01 * np.sin(2 * np.pi * t / 30.0)[:, None]
    action[:, 3:6] = 0.05 * np.sin(2 * np.pi * (t[:, None] / 45.0 + np.arange(3) / 3.0))
    action[:, 6] = np.isin(phase, (1, 2, 3, 4)).astype(np.float32)

    state = np.zeros((length, STATE_DIM), np.float32)
    state[:, :6] = np.concatenate([action[:1, :6], action[:-1, :6]]) + rng.normal(0, 0.002, (length, 6))
    state[:, 6:9] = np.gradient(state[:, :3], axis=0) * 30.0
    state[:, 9] = progress
    state[:, 11] = np.where(phase == 3, 15.0, 0.0)
    state[:, 12] = 0.08 * (1.0 - action[:, 6])

    base = _COLOURS[phase] * (0.5 + 0.5 * progress[:, None])
    images = {}
    for v, cam in enumerate(cameras):
        noise = rng.integers(0, 30, (length, image_size, image_size, 3))
        img = base[:, None, None, :] * (1.0 - 0.3 * v) + noise
        images[cam] = np.clip(img, 0, 255).astype(np.uint8)
    meta = {"seed": seed, "source": "synthetic"}
    return Episode(images=images, state=state, action=action, phase=phase.astype(np.int64), meta=meta)


def synthetic_dataset(
    cfg: PolicyConfig, episodes: int = 2, length: int = 120, seed: int = 0
) -> tuple[WindowDataset, PolicyConfig]:
    """Toy episodes cut by the trainer's own window builder, and ``cfg`` with their statistics filled in."""
    eps = [synthetic_episode(seed + i, length, cfg.image_size, cfg.cameras) for i in range(episodes)]
    actions = np.concatenate([e.action for e in eps])
    stats = compute_stats(np.concatenate([e.state for e in eps]), actions)
    cfg = replace(cfg, norm=stats.to_dict(), safety_box=fit_safety_box(actions))
    windows = WindowConfig(horizon=cfg.horizon, history=cfg.exec_len, cameras=cfg.cameras)
    return WindowDataset(eps, stats, windows, cfg.graph), cfg


def draw_batch(
    data: WindowDataset, batch: int, seq_len: int, rng: np.random.Generator
) -> dict[str, torch.Tensor]:
    """``batch`` random windows of ``seq_len`` ticks with random accepted-phase lags."""
    anchors = data.anchors(seq_len)
    pick = anchors[rng.integers(0, len(anchors), batch)]
    return data.batch(pick, seq_len, rng.integers(0, data.cfg.lag_max + 1, batch))
