"""Normalisation statistics of the 13-D state and the 7-D action: x_n = (x - μ) / max(σ, σ_min).

σ_min is a per-channel resolution below which variation does not matter physically (1 mm, 0.01 rad
≈ 0.6°, 1 mm/s, 0.1 N, 0.01 of the gripper command). Without it a channel the expert barely moves
(the tool's roll and pitch vary by ~0.002 rad in the demonstrations) would be blown up to unit
variance and dominate the L1 losses with jitter. The pose floors equal the integrator's σ floors.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tract_core.spaces import ACTION_DIM, STATE_DIM

STATE_STD_FLOOR = np.array([1e-3] * 3 + [1e-2] * 3 + [1e-3] * 3 + [1e-1] * 3 + [1e-3], dtype=np.float32)
ACTION_STD_FLOOR = np.array([1e-3] * 3 + [1e-2] * 3 + [1e-2], dtype=np.float32)


@dataclass(frozen=True)
class NormStats:
    state_mean: np.ndarray
    state_std: np.ndarray
    action_mean: np.ndarray
    action_std: np.ndarray

    def __post_init__(self) -> None:
        for name, dim in (("state", STATE_DIM), ("action", ACTION_DIM)):
            for kind in ("mean", "std"):
                v = np.asarray(getattr(self, f"{name}_{kind}"), dtype=np.float32)
                if v.shape != (dim,):
                    raise ValueError(f"{name} {kind} must have {dim} entries")
                object.__setattr__(self, f"{name}_{kind}", v)
        object.__setattr__(self, "state_std", np.maximum(self.state_std, STATE_STD_FLOOR))
        object.__setattr__(self, "action_std", np.maximum(self.action_std, ACTION_STD_FLOOR))

    def norm_state(self, x: np.ndarray) -> np.ndarray:
        return ((x - self.state_mean) / self.state_std).astype(np.float32)

    def norm_action(self, x: np.ndarray) -> np.ndarray:
        return ((x - self.action_mean) / self.action_std).astype(np.float32)

    def to_dict(self) -> dict:
        return {
            "state": {"mean": self.state_mean.tolist(), "std": self.state_std.tolist()},
            "action": {"mean": self.action_mean.tolist(), "std": self.action_std.tolist()},
        }

    @classmethod
    def from_dict(cls, d: dict) -> NormStats:
        return cls(d["state"]["mean"], d["state"]["std"], d["action"]["mean"], d["action"]["std"])


def compute_stats(state: np.ndarray, action: np.ndarray) -> NormStats:
    """Per-channel mean and standard deviation over frames: state [N, 13], action [N, 7]."""
    state, action = np.asarray(state, np.float64), np.asarray(action, np.float64)
    return NormStats(state.mean(0), state.std(0), action.mean(0), action.std(0))


def load_dataset_stats(dataset: Path) -> NormStats | None:
    """Stats from a LeRobot dataset's ``meta/stats.json`` (``observation.state`` / ``action``), if present."""
    path = Path(dataset) / "meta" / "stats.json"
    if not path.is_file():
        return None
    d = json.loads(path.read_text())
    try:
        s, a = d["observation.state"], d["action"]
        return NormStats(s["mean"], s["std"], a["mean"], a["std"])
    except (KeyError, ValueError):
        return None
