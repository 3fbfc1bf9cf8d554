"""Dataset normalisation x_n = (x - μ) / σ as torch buffers, and the data-derived safety box.

``PolicyConfig.norm`` holds the dataset's statistics in the format of
``tract_core.train.stats.NormStats.to_dict()`` ({"state": {"mean", "std"}, "action": {"mean", "std"}},
σ already floored); without it the normaliser is the identity (synthetic tests).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from tract_core.policy.config import PolicyConfig
from tract_core.spaces import ACTION_DIM, STATE_DIM


def fit_safety_box(actions: np.ndarray, margin: float = 0.02, floor_margin: float = 0.005) -> dict:
    """Attractor-position bounds for L_safe from the expert's commanded positions [T, 7] (metres).

    The box is the expert's range widened by ``margin``, except downwards, where only
    ``floor_margin`` is allowed: the expert's lowest attractor already sits below the board surface
    by the compliant pressing depth, so going further presses harder than any demonstration.
    """
    pos = np.asarray(actions, dtype=np.float64)[:, :3]
    lo = pos.min(0) - np.array([margin, margin, floor_margin])
    hi = pos.max(0) + margin
    return {"lo": lo.tolist(), "hi": hi.tolist()}


class Normalizer(nn.Module):
    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        n = cfg.norm or {
            "state": {"mean": [0.0] * STATE_DIM, "std": [1.0] * STATE_DIM},
            "action": {"mean": [0.0] * ACTION_DIM, "std": [1.0] * ACTION_DIM},
        }
        for key in ("state", "action"):
            for stat in ("mean", "std"):
                self.register_buffer(
                    f"{key}_{stat}", torch.tensor(n[key][stat], dtype=torch.float32), persistent=False
                )
        if cfg.safety_box is not None:
            lo = torch.tensor(cfg.safety_box["lo"], dtype=torch.float32)
            hi = torch.tensor(cfg.safety_box["hi"], dtype=torch.float32)
            self.register_buffer(
                "box_lo", (lo - self.action_mean[:3]) / self.action_std[:3], persistent=False
            )
            self.register_buffer(
                "box_hi", (hi - self.action_mean[:3]) / self.action_std[:3], persistent=False
            )
        else:
            self.box_lo = self.box_hi = None

    def state(self, x: Tensor) -> Tensor:
        return (x - self.state_mean) / self.state_std

    def action(self, x: Tensor) -> Tensor:
        return (x - self.action_mean) / self.action_std

    def unaction(self, x: Tensor) -> Tensor:
        return x * self.action_std + self.action_mean

    def gripper_raw(self, x: Tensor) -> Tensor:
        """Normalised gripper channel -> command in [0, 1]."""
        return (x * self.action_std[6] + self.action_mean[6]).clamp(0.0, 1.0)

    def gripper_norm(self, p: Tensor) -> Tensor:
        """Gripper command in [0, 1] -> normalised channel."""
        return (p - self.action_mean[6]) / self.action_std[6]
