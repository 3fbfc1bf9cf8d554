"""Demonstrations from a LeRobot v3.0 dataset into the training cache, on the 30 Hz grid."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm import tqdm

from tract_core.data.lerobot import LeRobotDataset
from tract_core.errors import UsageError
from tract_core.train.stats import NormStats, compute_stats, load_dataset_stats
from tract_core.train.timegrid import to_deployment_grid
from tract_core.train.windows import WindowConfig, WindowDataset
from tract_core.world import BENCHMARK, declaration


def dataset_stats(ds: LeRobotDataset) -> NormStats:
    """``meta/stats.json`` when it holds state and action statistics, else computed from the frames."""
    stats = load_dataset_stats(ds.root)
    if stats is not None:
        return stats
    frames = ds.frames
    return compute_stats(
        np.stack(frames["observation.state"].to_numpy()), np.stack(frames["action"].to_numpy())
    )


def load_demonstrations(
    root: str | Path, cfg: WindowConfig, progress: bool = True, stats: NormStats | None = None
) -> tuple[WindowDataset, dict]:
    """Decode every episode once (uint8 in memory), resample it to 30 Hz and cut its windows.

    ``stats`` normalises with another dataset's statistics (a calibration set is normalised as the
    training set is); None uses this dataset's own. Also returns the world the checkpoint will
    declare (``extra["world"]``): the dataset's benchmark, the scenes its episodes were recorded in
    and the policy cameras of ``cfg``.
    """
    root = Path(root)
    if not root.exists():
        raise UsageError(f"dataset {root} does not exist")
    ds = LeRobotDataset(root)
    if len(ds) == 0:
        raise UsageError(f"dataset {root} holds no episodes")
    if ds.benchmark != BENCHMARK:
        raise UsageError(
            f"dataset {root} was recorded on benchmark {ds.benchmark}, this is {BENCHMARK}: "
            "record it again (tract demos --out DIR)"
        )
    missing = set(cfg.cameras) - set(ds.cameras)
    if missing:
        raise UsageError(f"dataset {root} lacks camera(s) {sorted(missing)}; it has {ds.cameras}")
    if stats is None:
        stats = dataset_stats(ds)
    episodes = (to_deployment_grid(e, float(ds.fps)) for e in ds)
    windows = WindowDataset(tqdm(episodes, total=len(ds), desc="load", disable=not progress), stats, cfg)
    return windows, declaration(ds.scenes, cfg.cameras, ds.benchmark)
