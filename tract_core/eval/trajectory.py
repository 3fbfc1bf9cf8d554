"""A trial's TickRecords as aligned numpy columns, for the stall detector, judge, reviewer, contact table.

Only fields the control loop already put into each :class:`~tract_core.telemetry.TickRecord` are
used, and only the privileged, physical ones (oracle phase, grasp, TCP pose, attractor position,
dirt, pad force, μ under the pad) plus the command that was sent: never the policy's raw or accepted
phase, so every rule applies to A0 too.
A missing value becomes NaN (or -1 for the oracle phase, False for the grasp).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tract_core.spaces import ACTION_DIM
from tract_core.task_graph import Phase
from tract_core.telemetry import TickRecord


@dataclass(frozen=True)
class Trajectory:
    tick: np.ndarray  # int[N]
    time_s: np.ndarray  # float[N]
    oracle_phase: np.ndarray  # int[N], -1 where unknown
    grasped: np.ndarray  # bool[N]
    ee_pos: np.ndarray  # float[N, 3] TCP position [m]
    ee_quat: np.ndarray  # float[N, 4] TCP orientation, wxyz
    command: np.ndarray  # float[N, 7] action sent to the environment (NaN where none)
    dirt: np.ndarray  # float[N] remaining fraction of the initial dirt texels
    force: np.ndarray  # float[N] pad normal force [N]
    attractor_pos: np.ndarray  # float[N, 3] commanded attractor after the env's clamps [m]
    pad_mu: np.ndarray  # float[N] sliding μ under the pad (NaN without contact)

    def __len__(self) -> int:
        return len(self.tick)

    @property
    def hz(self) -> float:
        """Control rate, from the clock the loop stamped (30 Hz)."""
        if len(self) < 2:
            return 30.0
        return float((len(self) - 1) / (self.time_s[-1] - self.time_s[0]))

    @classmethod
    def from_records(cls, records: Sequence[TickRecord]) -> Trajectory:
        def vec(x: np.ndarray | None, n: int) -> np.ndarray:
            return np.full(n, np.nan) if x is None else np.asarray(x, dtype=float)[:n]

        def num(x: float | None) -> float:
            return np.nan if x is None else float(x)

        pose = np.array([vec(r.ee_pose, 7) for r in records]).reshape(-1, 7)
        return cls(
            tick=np.array([r.tick for r in records], dtype=int),
            time_s=np.array([r.time_s for r in records], dtype=float),
            oracle_phase=np.array(
                [-1 if r.oracle_phase is None else r.oracle_phase for r in records], dtype=int
            ),
            grasped=np.array([bool(r.grasped) for r in records], dtype=bool),
            ee_pos=pose[:, :3],
            ee_quat=pose[:, 3:],
            command=np.array([vec(r.command, ACTION_DIM) for r in records]).reshape(-1, ACTION_DIM),
            dirt=np.array([num(r.dirt_remaining) for r in records]),
            force=np.array([num(r.contact_force) for r in records]),
            attractor_pos=np.array([vec(r.attractor_pose, 3) for r in records]).reshape(-1, 3),
            pad_mu=np.array([num(r.pad_mu) for r in records]),
        )


def first_wipe_dirt(traj: Trajectory, wipe_phase: int = Phase.P3) -> float | None:
    """The dirt left on the last tick of the first (oracle) wiping run, before any re-wipe.

    This separates the generator's first pass from what the P4 -> P2 re-wipes added; None while
    the first wiping run has not ended.
    """
    runs = phase_runs(traj.oracle_phase)
    for i, (phase, _, last) in enumerate(runs):
        if phase == wipe_phase:
            return float(traj.dirt[last]) if i + 1 < len(runs) else None
    return None


def phase_runs(phases: np.ndarray) -> list[tuple[int, int, int]]:
    """Run-length encoding of a framewise phase sequence: (phase, first index, last index) per run."""
    p = np.asarray(phases)
    if len(p) == 0:
        return []
    cuts = np.flatnonzero(p[1:] != p[:-1]) + 1
    starts = np.r_[0, cuts]
    ends = np.r_[cuts - 1, len(p) - 1]
    return [(int(p[s]), int(s), int(e)) for s, e in zip(starts, ends, strict=True)]
