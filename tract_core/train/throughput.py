"""Training throughput of one stage (frames per second through forward, backward and the optimizer step).

Used to size the default step counts (docs/training.md) and by ``tract bench``. The windows come
from random episodes of realistic length, since the cost does not depend on the pixel values.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from tract_core.data.episode import Episode
from tract_core.policy.config import PolicyConfig
from tract_core.policy.losses import StageSpec
from tract_core.policy.model import build_model
from tract_core.policy.norm import fit_safety_box
from tract_core.spaces import ACTION_DIM, STATE_DIM
from tract_core.train.pipeline import stage_parameters
from tract_core.train.stats import compute_stats
from tract_core.train.windows import WindowConfig, WindowDataset


def random_episode(cfg: PolicyConfig, length: int, rng: np.random.Generator) -> Episode:
    """Noise images and states with a legal phase chain P0..P5 in equal runs."""
    s = cfg.image_size
    phase = np.minimum(np.arange(length) * cfg.num_phases // length, cfg.num_phases - 1)
    return Episode(
        images={c: rng.integers(0, 256, (length, s, s, 3), dtype=np.uint8) for c in cfg.cameras},
        state=rng.normal(size=(length, STATE_DIM)).astype(np.float32),
        action=rng.normal(size=(length, ACTION_DIM)).astype(np.float32),
        phase=phase.astype(np.int64),
    )


def stage_throughput(
    cfg: PolicyConfig,
    stage: str,
    batch_size: int,
    seq_len: int,
    steps: int = 6,
    episode_length: int = 1000,
    device: str = "cpu",
) -> float:
    """Median frames/s (B·L per step) of ``stage`` over ``steps`` timed steps after one warm-up step."""
    rng = np.random.default_rng(0)
    episodes = [random_episode(cfg, episode_length, rng) for _ in range(2)]
    state = np.concatenate([e.state for e in episodes])
    action = np.concatenate([e.action for e in episodes])
    stats = compute_stats(state, action)
    box = fit_safety_box(action)
    cfg = PolicyConfig.from_dict({**cfg.to_dict(), "norm": stats.to_dict(), "safety_box": box})
    window = WindowConfig(horizon=cfg.horizon, history=cfg.exec_len, cameras=cfg.cameras)
    data = WindowDataset(episodes, stats, window)
    model = build_model(cfg).to(device).train()
    optimizer = torch.optim.AdamW(stage_parameters(model, stage), lr=1e-4)
    anchors = data.anchors(seq_len)
    spec = StageSpec.preset(stage, cfg.arch, 1.0, cfg.rework_evidence)
    times = []
    for i in range(steps + 1):
        rows = anchors[rng.integers(0, len(anchors), batch_size)]
        t0 = time.perf_counter()
        lags = rng.integers(0, window.lag_max + 1, batch_size)
        batch = {k: v.to(device) for k, v in data.batch(rows, seq_len, lags).items()}
        loss = model.compute_losses(batch, spec)["total"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        if i:
            times.append(time.perf_counter() - t0)
    return batch_size * seq_len / float(np.median(times))
