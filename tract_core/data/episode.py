"""One recorded episode, as the scripted expert and the teleop recorder hand it to the writer."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tract_core.spaces import ACTION_DIM, STATE_DIM


@dataclass
class Episode:
    """Frame t holds the observation at tick t and the action commanded at tick t.

    ``meta`` is JSON-serialisable and goes into the episode metadata: at least ``seed``,
    ``friction`` (condition, board friction, patches), ``source`` ("scripted" or "teleop"),
    ``success`` and ``wipe_completion``.
    """

    images: dict[str, np.ndarray]  # camera name -> uint8[T, H, W, 3]
    state: np.ndarray  # float32[T, 13]
    action: np.ndarray  # float32[T, 7]
    phase: np.ndarray  # int64[T], per-frame phase label
    task: str = "wipe the marker off the board"
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        T = len(self.state)
        if self.state.shape != (T, STATE_DIM) or self.action.shape != (T, ACTION_DIM):
            raise ValueError(f"state/action must be [T,{STATE_DIM}]/[T,{ACTION_DIM}]")
        if self.phase.shape != (T,):
            raise ValueError("phase must be [T]")
        for name, im in self.images.items():
            if im.ndim != 4 or im.shape[0] != T or im.shape[-1] != 3 or im.dtype != np.uint8:
                raise ValueError(f"camera {name!r} must be uint8[T,H,W,3] with T={T}")

    def __len__(self) -> int:
        return len(self.state)
