"""The predeclared intervention criterion: a stall is persistent valid commands without task progress.

Over a sliding window of the last W = ``window_s`` x f ticks (f = 30 Hz), the task made progress if
any of these physical, privileged facts changed (all read from the TickRecords):

- dirt removed: d(first) - d(last) >= ``min_dirt_removed`` (fraction of the initial marker texels);
- the TCP moved: max_i ||p_i - p_first|| >= ``min_displacement`` (any direction, so a retreat or a
  search counts; a sticking pad that creeps a few millimetres does not);
- the TCP turned: max_i angle(R_first^T R_i) >= ``min_rotation``;
- the oracle phase changed, or the grasp changed (picked up or released).

A stall fires on the first tick at which the window is full, every tick in it sent a finite command
(the controller kept commanding: otherwise the loop itself stops on divergence), and none of the
above happened. It ends the trial, identically for every variant. The window is 10 horizons of the
integrator's rise time (τ_rise = 0.5 s) and 5 policy horizons (H = 30 ticks), so an autonomous
recovery, by the integrator or by re-planning, has time to show; the expert never holds still that
long (its longest pause is 0.7 s).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from tract_core.telemetry import TickRecord


@dataclass(frozen=True)
class StallConfig:
    window_s: float = 5.0
    min_dirt_removed: float = 0.002
    min_displacement: float = 0.02  # [m]
    min_rotation: float = 0.15  # [rad]
    tick_hz: float = 30.0

    @property
    def window(self) -> int:
        return max(2, round(self.window_s * self.tick_hz))


@dataclass(frozen=True)
class Stall:
    start_tick: int  # first tick of the window without progress
    tick: int  # tick at which the stall was declared
    detail: str


class StallDetector:
    """Feed every TickRecord to :meth:`update`; it returns a :class:`Stall` once, when one fires."""

    def __init__(self, config: StallConfig | None = None) -> None:
        self.config = config or StallConfig()
        self._window: deque[tuple] = deque(maxlen=self.config.window)

    def reset(self) -> None:
        self._window.clear()

    def update(self, rec: TickRecord) -> Stall | None:
        cmd = rec.command
        valid = cmd is not None and bool(np.all(np.isfinite(cmd)))
        pose = np.full(7, np.nan) if rec.ee_pose is None else np.asarray(rec.ee_pose, dtype=float)
        dirt = np.nan if rec.dirt_remaining is None else float(rec.dirt_remaining)
        self._window.append((rec.tick, valid, pose, rec.oracle_phase, bool(rec.grasped), dirt))
        if len(self._window) < self.config.window:
            return None
        ticks, valid, poses, phases, grasped, dirt = zip(*self._window, strict=True)
        if not all(valid):
            return None
        c = self.config
        poses = np.stack(poses)
        moved = float(np.max(np.linalg.norm(poses[:, :3] - poses[0, :3], axis=1)))
        turned = float(np.max(_angle(poses[0, 3:], poses[:, 3:])))
        removed = dirt[0] - dirt[-1]
        if (
            len(set(phases)) > 1
            or len(set(grasped)) > 1
            or removed >= c.min_dirt_removed
            or moved >= c.min_displacement
            or turned >= c.min_rotation
        ):
            return None
        detail = (
            f"no progress for {c.window_s:.1f} s: TCP moved {1000 * moved:.1f} mm, turned {turned:.3f} rad, "
            f"dirt removed {100 * removed:.2f}%, oracle phase {phases[-1]}"
        )
        return Stall(start_tick=int(ticks[0]), tick=int(ticks[-1]), detail=detail)


def _angle(q0: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotation angle between unit quaternion q0 (4,) and each row of q [N, 4]: 2 acos |<q0, q>|."""
    dot = np.abs(q @ q0) / (np.linalg.norm(q, axis=1) * np.linalg.norm(q0))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))
